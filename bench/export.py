"""Benchmark: ``swarm export --mcap`` of a 60 s, 25-drone run (v24_lemniscate).

Flies the scenario, stretched to ``--seconds`` (60: the size the target is set at),
in-process once (not timed), then times the export
``--repeat`` times each way, Foxglove's schemas and JSON, and ROS 2 (CDR), in this
process, and prints the figures, the messages written and the file sizes beside the
target (under 10 s).

Run from the repository root::

    python bench/export.py [--scenario v24_lemniscate] [--seconds 60] [--repeat 3] [--json]

A benchmark prints figures; it does not fail.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
from dataclasses import replace
from pathlib import Path
from typing import Any

from machine import facts

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

TARGET_S = 10.0  # the "under 10 s here"


def main(scenario: str = "v24_lemniscate", seconds: float = 60.0, repeat: int = 3,
         as_json: bool = False) -> dict[str, Any]:
    from swarm.analysis.export import export_mcap
    from swarm.analysis.report import write_run
    from swarm.engine import warmup
    from swarm.engine.sim import simulate
    from swarm.scenario import load_scenario

    s = replace(load_scenario(scenario), duration_s=seconds)
    warmup.ensure(["engine"], s)
    out: dict[str, Any] = {"command": f"python bench/export.py --scenario {scenario} "
                                      f"--seconds {seconds:g} --repeat {repeat} --json",
                           "machine": facts(), "scenario": scenario,
                           "drones": len(s.drones), "duration_s": s.duration_s,
                           "log_hz": s.log_hz, "target_s": TARGET_S}
    with tempfile.TemporaryDirectory(prefix="bench-export-") as tmp:
        run = Path(tmp) / "run"
        result = simulate(s)
        result.events = [{"t": 0.0, "wall": 0.0, "kind": "start", "detail": "bench"},
                         *result.events]
        write_run(result, run, plots=False)
        for kind, ros2 in (("foxglove", False), ("ros2", True)):
            times, info = [], {}
            for k in range(repeat):
                info = export_mcap(run, Path(tmp) / f"{kind}-{k}.mcap", ros2=ros2)
                times.append(info["seconds"])
            out[kind] = {"seconds": times, "median_s": statistics.median(times),
                         "messages": info["messages"], "topics": len(info["topics"]),
                         "bytes": Path(info["out"]).stat().st_size}
    if as_json:
        print(json.dumps(out, indent=2, allow_nan=False))
    else:
        print(f"swarm export of {scenario} ({out['drones']} drones, {s.duration_s:g} s at "
              f"{s.log_hz:g} Hz), {repeat} times each, target < {TARGET_S:g} s:")
        for kind in ("foxglove", "ros2"):
            r = out[kind]
            print(f"  {kind:8s}: median {r['median_s']:.2f} s (range "
                  f"{min(r['seconds']):.2f}-{max(r['seconds']):.2f} s), {r['messages']} "
                  f"messages on {r['topics']} topics, {r['bytes'] / 1e6:.1f} MB")
        print(f"  load average {out['machine']['load_average_1min']} on "
              f"{out['machine']['cores']} cores")
    return out


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="v24_lemniscate")
    parser.add_argument("--seconds", type=float, default=60.0, help="flown [s]")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    ns = parser.parse_args()
    main(ns.scenario, ns.seconds, ns.repeat, ns.json)
