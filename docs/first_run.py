"""The README's figures of a new user's first launch, from what
``python bench/first_run.py --json`` printed (kept in ``docs/first_run.json``).

    python bench/first_run.py --json > docs/first_run.json   # measure (about 5 min)
    python docs/first_run.py           # print the block (Markdown)
    python docs/first_run.py --write   # replace it in README.md

``tests/test_readme.py`` checks that README.md holds the block of the JSON file.
"""

from __future__ import annotations

from pathlib import Path

import readme_blocks

MEASURED = Path(__file__).resolve().parent / "first_run.json"
BLOCK = "first-run"


def block(r: dict) -> str:
    q, b, w = r["quiet"], r["busy"], r["warm"]
    return (f"On a {r['cpus']}-core machine with an empty cache, a fresh install's first "
            f"`swarm launch {r['scenario']}` took {q['wall_s']:.0f} s, {q['kernels_s']:.0f} s "
            f"of it compiling; beside a CPU-bound process, {b['wall_s']:.0f} s "
            f"({b['kernels_s']:.0f} s compiling). Once compiled, a launch took "
            f"{w['wall_s']:.0f} s, its drones {w['startup_s']:.1f} s from spawn to the first "
            f"tick (`python bench/first_run.py` measures all three).")


def main() -> None:
    readme_blocks.main(__doc__, lambda: {BLOCK: block(readme_blocks.measured(MEASURED))})


if __name__ == "__main__":
    main()
