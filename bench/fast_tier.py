"""The developer's fast loop: how long ``python -m pytest -m "not slow"`` takes here, and
how many tests it runs (the README prints it, from ``--json``: ``docs/fast_tier.py``).

    python bench/fast_tier.py            # one line
    python bench/fast_tier.py --json     # strict JSON (docs/fast_tier.json)

The tier is every test that starts no process, no network session, no browser and no
long run (the ``slow`` marker, see pyproject.toml); CI runs them all.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
COMMAND = [sys.executable, "-m", "pytest", "-q", "-m", "not slow", "-p", "no:cacheprovider"]


def measure() -> dict:
    """Run the tier once from the repository root; its counts and wall time [s]."""
    t0 = time.perf_counter()
    done = subprocess.run(COMMAND, cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    tail = done.stdout.strip().splitlines()[-1] if done.stdout.strip() else ""
    counts = {k: int(n) for n, k in re.findall(r"(\d+) (passed|failed|skipped|deselected|error)",
                                               tail)}
    return {"command": 'python -m pytest -m "not slow"', "returncode": done.returncode,
            "wall_s": wall, "cpus": os.cpu_count(), "summary": tail,
            "passed": counts.get("passed", 0), "failed": counts.get("failed", 0),
            "skipped": counts.get("skipped", 0), "deselected": counts.get("deselected", 0)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", action="store_true", help="print strict JSON")
    r = measure()
    if p.parse_args().json:
        print(json.dumps(r, allow_nan=False, indent=1))
    else:
        print(f"{r['command']}: {r['passed']} passed, {r['skipped']} skipped, "
              f"{r['deselected']} slow ones left out, in {r['wall_s']:.0f} s on "
              f"{r['cpus']} cores")
    sys.exit(0 if r["returncode"] == 0 else 1)


if __name__ == "__main__":
    main()
