"""The README's table of scripted baselines in ``formation_v0``, generated from what
``python -m swarm.env.evaluate SCENARIO --policy P --episodes 20 --json`` prints.

    python docs/env_table.py           # print the table (Markdown)
    python docs/env_table.py --write   # replace it in README.md

``tests/test_readme.py`` checks that README.md holds this table, to the printed digits.
"""

from __future__ import annotations

from pathlib import Path

import readme_blocks

from swarm.env.evaluate import evaluate

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = ROOT / "scenarios" / "triangle_wind.toml"
POLICIES = ("zero", "decentralised_pd")
EPISODES = 20
BLOCK = "env-baselines"


def rows() -> dict[str, dict]:
    return {p: evaluate(str(SCENARIO), p, EPISODES) for p in POLICIES}


def table(r: dict[str, dict]) -> str:
    lines = ["| policy | formation error [m] | collisions | terminated | return |",
             "| --- | ---: | ---: | ---: | ---: |"]
    for p, row in r.items():
        cells = [f"{row[k]['mean']:.{d}f} ± {row[k]['std']:.{d}f}"
                 for k, d in (("formation_error_m", 4), ("collisions", 2),
                              ("terminated", 2), ("return", 1))]
        lines.append(f"| {p} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    readme_blocks.main(__doc__, lambda: {BLOCK: table(rows())})

if __name__ == "__main__":
    main()
