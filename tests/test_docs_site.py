"""The documentation site builds with ``mkdocs build --strict`` (a dead link, a dead
anchor or a page missing from the nav fails it), and the README stays a short front page."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README_MAX_LINES = 200


def build(root: Path, out: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    return subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir",
                           str(out)], cwd=root, capture_output=True, text=True, env=env,
                          timeout=300)


@pytest.mark.slow
def test_the_site_builds_strictly_and_a_dead_link_fails_it(tmp_path):
    pytest.importorskip("mkdocs", reason="the docs extra builds the site")
    pytest.importorskip("mkdocstrings")
    done = build(ROOT, tmp_path / "site")
    assert done.returncode == 0, done.stdout + done.stderr
    assert (tmp_path / "site" / "formation" / "index.html").exists()
    copy = tmp_path / "copy"  # the same site with one dead link in it
    shutil.copytree(ROOT / "docs", copy / "docs")
    shutil.copy(ROOT / "mkdocs.yml", copy)
    page = copy / "docs" / "formation.md"
    page.write_text(page.read_text() + "\nSee [the missing page](no-such-page.md#nowhere).\n")
    broken = build(copy, tmp_path / "broken")
    assert broken.returncode != 0 and "no-such-page.md" in broken.stdout + broken.stderr


def test_the_readme_is_a_front_page_that_links_every_page():
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= README_MAX_LINES
    pages = {p.name for p in (ROOT / "docs").glob("*.md")} - {"index.md"}
    linked = {p for p in pages if f"](docs/{p})" in text}
    assert linked == pages, pages - linked
