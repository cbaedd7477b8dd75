"""The README's figure of the fast loop, from what ``python bench/fast_tier.py --json``
printed (kept in ``docs/fast_tier.json``).

    python bench/fast_tier.py --json > docs/fast_tier.json   # measure (a few minutes)
    python docs/fast_tier.py           # print the block (Markdown)
    python docs/fast_tier.py --write   # replace it in README.md

``tests/test_readme.py`` checks that README.md holds the block of the JSON file.
"""

from __future__ import annotations

from pathlib import Path

import readme_blocks

MEASURED = Path(__file__).resolve().parent / "fast_tier.json"
BLOCK = "fast-tier"


def block(r: dict) -> str:
    return (f"{r['passed']} tests in {r['wall_s']:.0f} s on a {r['cpus']}-core machine, "
            f"leaving out the {r['deselected']} slow ones that CI runs too "
            f"(`python bench/fast_tier.py` measures it).")


def main() -> None:
    readme_blocks.main(__doc__, lambda: {BLOCK: block(readme_blocks.measured(MEASURED))})


if __name__ == "__main__":
    main()
