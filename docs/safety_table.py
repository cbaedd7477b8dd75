"""The README's table of formations that change shape and lose drones, with and without
the safety filter between drones (``formation.safety``), from the runs' metrics.

    python docs/safety_table.py           # print the table (Markdown)
    python docs/safety_table.py --write   # replace it in README.md

Per scenario (reconfigure_swap: a V to a line abreast and back along crossing paths;
replace_lost: a V that loses two drones and closes ranks) and filter: the closest two
drones came [m], how long any pair was closer than ``formation.min_separation_m`` [s],
the RMS formation error after ``trajectory.start_s`` [m], and how many exchanges the
filter changed a drone's command at (summed over the drones) with its largest change
[m/s^2]: what ``metrics.json`` holds (``swarm.analysis.report.run_metrics``).
``tests/test_readme.py`` checks that README.md holds this table, to the printed digits,
and what the README says of it.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import readme_blocks
from readme_blocks import cell

from swarm.analysis.report import run_metrics
from swarm.engine.sim import simulate
from swarm.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = ("reconfigure_swap", "replace_lost")
BLOCK = "safety-table"  # its name in README.md (readme_blocks)
FILTERS = ("none", "cbf")


def reports() -> dict[tuple[str, str], dict]:
    """``{(scenario, filter): metrics.json}`` for each scenario, without and with it."""
    out = {}
    for name in SCENARIOS:
        s = load_scenario(ROOT / "scenarios" / f"{name}.toml")
        for safety in FILTERS:
            run = simulate(replace(s, formation=replace(s.formation, safety=safety)))
            out[name, safety] = run_metrics(run)
    return out


def table(reps: dict[tuple[str, str], dict]) -> str:
    """The Markdown table of :func:`reports`."""
    lines = ["| scenario | safety | closest [m] | time too close [s] | RMS formation [m] "
             "| commands changed | largest change [m/s^2] |",
             "| --- | --- | ---: | ---: | ---: | ---: | ---: |"]
    for (name, safety), m in reps.items():
        sw, guard = m["swarm"], m.get("safety")
        cells = (cell(sw["min_separation_m"]), cell(sw["time_below_separation_s"], 2),
                 cell(sw["rms_formation_error_m"]),
                 "-" if guard is None else str(guard["changed"]),
                 "-" if guard is None else cell(guard["largest_change_mps2"], 2))
        lines.append(f"| {name} | {safety} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    readme_blocks.main(__doc__, lambda: {BLOCK: table(reports())})


if __name__ == "__main__":
    main()
