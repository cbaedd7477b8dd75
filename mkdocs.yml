# The documentation site: `pip install '.[docs]' && mkdocs serve` (or `mkdocs build
# --strict`, which tests/test_docs_site.py runs: a dead link or anchor fails it).
site_name: ladrc-swarm
site_description: Multi-agent quadrotor formation flight with Linear ADRC, one process per drone over Zenoh
docs_dir: docs
site_dir: site
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Scenarios: scenarios.md
  - Formation flight: formation.md
  - The paper reproduced: paper.md
  - Controllers: controllers.md
  - The PettingZoo environment: env.md
  - Distributed runs: distributed.md
  - The web view: web.md
  - Recordings (MCAP, Foxglove, ROS 2): recordings.md
  - Architecture: architecture.md
  - Benchmarks: benchmarks.md
  - API: api.md
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          options:
            show_source: false
            docstring_style: google
            show_root_heading: true
            heading_level: 2
            members_order: source
exclude_docs: |
  *.py
  *.json
