"""The README's formation figures are what the commands print, and say what they claim."""

from __future__ import annotations

from pathlib import Path

import pytest
from docs_scripts import readme_blocks

ROOT = Path(__file__).resolve().parent.parent
# The table prints metres to 3 decimals and gains to 2: a figure may differ by one unit
# in its last digit (another CPU or BLAS rounding the same run differently), no more.
TOL = {2: 0.011, 3: 0.0011}


def _rows(table: str) -> dict[tuple[str, str], list[str]]:
    out = {}
    for line in table.splitlines()[2:]:
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        out[(cells[0], cells[1])] = cells[2:]
    return out


@pytest.fixture(scope="module")
def generated():
    gen = readme_blocks.load("formation_table")
    reps = gen.reports()
    return gen, reps, gen.table(reps)


def test_the_readme_formation_table_is_the_generated_one(generated):
    gen, _, table = generated
    text = (ROOT / "README.md").read_text()
    block = readme_blocks.block(text, gen.BLOCK)
    assert block, "README.md lacks the generated formation table"
    ours, theirs = _rows(table), _rows(block)
    assert ours.keys() == theirs.keys()
    for key, cells in ours.items():
        for got, shown in zip(cells, theirs[key], strict=True):
            if got == "-" or shown == "-":
                assert got == shown, key
                continue
            digits = len(shown.split(".")[1])
            assert abs(float(got) - float(shown)) <= TOL[digits], (key, got, shown)


def test_consensus_ladrc_beats_decentralised_pd_on_every_formation(generated):
    _, reps, _ = generated
    for name, by_law in reps.items():
        ours, theirs = by_law["pva"]["consensus_ladrc"], by_law["pva"]["decentralised_pd"]
        assert ours["rms_formation_error_m"] < theirs["rms_formation_error_m"], name
        assert ours["max_formation_error_m"] < theirs["max_formation_error_m"], name


def test_a_twelve_row_v_holds_together_under_pva_and_not_under_pv(generated):
    _, reps, _ = generated
    v24 = reps["v24_lemniscate"]
    drones = v24["pva"]["consensus_ladrc"]["drones"]
    assert max(d["max_formation_error_m"] or 0.0 for d in drones.values()) < 0.5
    assert v24["pva"]["consensus_ladrc"]["saturation_after_start_s"] == 0.0
    assert v24["pv"]["consensus_ladrc"]["max_formation_error_m"] > 1.0


def test_along_the_chain_pva_errors_grow_slowly_and_pv_ones_fast(generated):
    _, reps, _ = generated
    for law, low, high in (("pva", 0.0, 3.0), ("pv", 10.0, float("inf"))):
        by_hop = reps["chain12_corners"][law]["consensus_ladrc"]["max_formation_error_by_hop_m"]
        ratio = by_hop["11"] / by_hop["1"]
        assert low < ratio < high, (law, ratio)
