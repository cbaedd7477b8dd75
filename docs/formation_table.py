"""The README's formation table, generated from what the commands print.

    python docs/formation_table.py           # print the table (Markdown)
    python docs/formation_table.py --write   # replace it in README.md

Per scenario, the rows of ``swarm compare SCENARIO --json`` (the pva law, the default:
all four controllers of the 2 x 2 design) and ``swarm compare SCENARIO --law pv --json``
(consensus-LADRC under the law before): RMS and max formation error, the rotors' time
saturated after ``trajectory.start_s``, the string gain and the spacing errors' growth
per hop.
``tests/test_readme.py`` checks that README.md holds this table, to the printed digits.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import readme_blocks
from readme_blocks import cell

from swarm.analysis.compare import compare
from swarm.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = ("triangle_wind", "v7_lemniscate", "v5_corners", "chain12_corners",
             "v24_lemniscate")
BLOCK = "formation-table"  # its name in README.md (readme_blocks)
ROWS = (("consensus_ladrc", "pva", "consensus-LADRC, pva"),
        ("consensus_ladrc", "pv", "consensus-LADRC, pv"),
        ("decentralised_pd", "pva", "decentralised PD"),
        ("decentralised_ladrc", "pva", "decentralised LADRC"),  # the 2 x 2 design's
        ("consensus_pd", "pva", "consensus PD, pva"))  # other two cells


def reports() -> dict[str, dict[str, dict]]:
    """``{scenario: {law: compare report}}`` for every shipped formation scenario."""
    out: dict[str, dict[str, dict]] = {}
    for name in SCENARIOS:
        s = load_scenario(ROOT / "scenarios" / f"{name}.toml")
        out[name] = {law: compare(replace(s, formation=replace(s.formation, law=law)), None)
                     for law in ("pva", "pv")}
    return out


def table(reps: dict[str, dict[str, dict]]) -> str:
    """The Markdown table of :func:`reports`."""
    lines = ["| scenario | controller | RMS formation [m] | max formation [m] "
             "| saturated after start [s] | string gain | spacing growth per hop |",
             "| --- | --- | ---: | ---: | ---: | ---: | ---: |"]
    for name, by_law in reps.items():
        for ctrl, law, label in ROWS:
            r = by_law[law][ctrl]
            cells = (cell(r["rms_formation_error_m"]), cell(r["max_formation_error_m"]),
                     cell(r["saturation_after_start_s"], 2), cell(r["string_gain"], 2),
                     cell(r["spacing_growth_per_hop"], 2))
            lines.append(f"| {name} | {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    readme_blocks.main(__doc__, lambda: {BLOCK: table(reports())})


if __name__ == "__main__":
    main()
