"""The README's table of formations whose leader leaves the plan, generated from what
``swarm compare SCENARIO --json`` prints.

    python docs/leader_table.py           # print the table (Markdown)
    python docs/leader_table.py --write   # replace it in README.md

Per scenario, the four cells of the 2 x 2 design: RMS and max formation error and the
rotors' time saturated after ``trajectory.start_s``; beside each scenario the same
scenario with its leader left on the plan (no detours, no push: :func:`on_plan`), to
show what leaving the plan costs each controller. ``tests/test_readme.py`` checks that
README.md holds this table, to the printed digits, and what the README says of it.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import readme_blocks
from readme_blocks import cell

from swarm.analysis.compare import compare
from swarm.scenario import Leader, Scenario, load_scenario

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = ("leader_detour", "leader_pushed")
BLOCK = "leader-table"  # its name in README.md (readme_blocks)
ROWS = (("consensus_ladrc", "consensus-LADRC"), ("decentralised_ladrc", "decentralised LADRC"),
        ("consensus_pd", "consensus PD"), ("decentralised_pd", "decentralised PD"))
ON_PLAN = " (on the plan)"  # the label's suffix for the scenario without its detours


def on_plan(s: Scenario) -> Scenario:
    """``s`` with its leader left on the plan: no detours, and no ``d(t)``."""
    return replace(s, leader=Leader(), disturbance=replace(s.disturbance, enabled=False))


def reports() -> dict[str, dict]:
    """``{label: compare report}``: each scenario, then the same on the plan."""
    out: dict[str, dict] = {}
    for name in SCENARIOS:
        s = load_scenario(ROOT / "scenarios" / f"{name}.toml")
        out[name] = compare(s, None)
        out[name + ON_PLAN] = compare(on_plan(s), None)
    return out


def table(reps: dict[str, dict]) -> str:
    """The Markdown table of :func:`reports`."""
    lines = ["| scenario | controller | RMS formation [m] | max formation [m] "
             "| saturated after start [s] |",
             "| --- | --- | ---: | ---: | ---: |"]
    for name, rep in reps.items():
        for ctrl, label in ROWS:
            r = rep[ctrl]
            cells = (cell(r["rms_formation_error_m"]), cell(r["max_formation_error_m"]),
                     cell(r["saturation_after_start_s"], 2))
            lines.append(f"| {name} | {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    readme_blocks.main(__doc__, lambda: {BLOCK: table(reports())})


if __name__ == "__main__":
    main()
