"""The benchmarks page (docs/benchmarks.md) shows what the bench scripts printed with
``--json`` (kept in docs/bench/), rendered by docs/benchmarks.py, and no history. Runs no
benchmark."""

from __future__ import annotations

import re

import pytest
from docs_scripts import readme_blocks

gen = readme_blocks.load("benchmarks")
PAGE = readme_blocks.ROOT / "docs" / "benchmarks.md"


def strict(script: str) -> dict:
    return readme_blocks.measured(gen.MEASURED / f"{script}.json")  # no NaN or Infinity


@pytest.mark.parametrize("script", gen.SCRIPTS)
def test_each_block_is_the_rendering_of_its_saved_json(script):
    r = strict(script)
    assert {"command", "machine", *gen.NEEDS[script]} <= r.keys()
    assert set(gen.MACHINE) <= r["machine"].keys()
    assert r["command"].startswith(f"python bench/{script}.py ")
    assert r["command"].endswith(" --json")
    assert readme_blocks.shown(gen.block_name(script)) == gen.render(script, r)


def test_the_readme_shows_the_shards_figures_the_bench_printed():
    r = strict("distributed")
    assert r["shards"] and readme_blocks.shown(gen.README_SHARDS) == gen.readme_shards(r)


def test_the_readme_shows_the_soak_figures_the_bench_printed():
    r, long = strict("soak"), strict(gen.LONG_SOAK)
    assert long["command"].startswith("python bench/soak.py --minutes 60 ")
    assert long["command"].endswith(" --json") and long["flight_s"] == 3600.0
    assert r["processes"] and readme_blocks.shown(gen.README_SOAK) == gen.readme_soak(r, long)


def test_every_saved_json_is_one_the_page_or_the_readme_shows():
    assert {p.stem for p in gen.MEASURED.glob("*.json")} == {*gen.SCRIPTS, gen.LONG_SOAK}


def test_the_machine_the_prose_names_is_the_one_that_measured():
    cores = {strict(s)["machine"]["cores"] for s in gen.SCRIPTS}
    prose = set(re.findall(r"\b(\d+)-core\b", PAGE.read_text()))
    assert prose == {str(c) for c in cores}


def test_the_page_has_no_history():
    text = PAGE.read_text()
    hashes = [w for w in re.findall(r"\b[0-9a-f]{7,40}\b", text)
              if re.search(r"[0-9]", w) and re.search(r"[a-f]", w)]
    assert not hashes
    for words in ("session", "before this", "alternated with"):
        assert words not in text.lower(), words


def test_what_the_controllers_page_says_of_the_ratio_is_the_measured_one():
    """docs/controllers.md and docs/paper.md: compiled, LADRC/PD "comes out near 1, not
    3" (here: within [0.7, 1.5], this host's noise on two figures of 0.2 us)."""
    r = strict("controllers")["ladrc_over_pd"]
    assert 0.7 <= r["compiled"] <= 1.5 and r["paper"] == 3.0
