"""The README's table of formation error against link delay, in real time, measured on
real links (network namespaces and the fault relay of ``tests/net/``; needs root).

    python docs/net_delay_table.py --measure > docs/net_delay.json   # fly (about 5 min)
    python docs/net_delay_table.py            # print the table (Markdown) of the JSON
    python docs/net_delay_table.py --write    # replace it in README.md

Each row is one ``swarm launch --realtime`` of ``triangle_wind`` flown for
:data:`FLIGHT_S` with every drone in a namespace of its own behind a relay that delays
its way up by the link delay (no jitter, no loss: every state crosses one delayed hop,
``tests/net/flight.py``), for consensus-LADRC (the scenario's controller, ``--coupling
consensus``) and decentralised PD (``--coupling decentralised --controller pd``, the
baseline of ``swarm compare``). The errors are the run's metrics (RMS and max formation
error after ``trajectory.start_s``); beside them the median delay the followers measured,
sender to inbox, and the deadline misses. ``tests/test_netns.py`` checks that README.md
holds the table of the JSON, and flies one row again to compare.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import readme_blocks
from readme_blocks import cell

ROOT = Path(__file__).resolve().parent.parent
MEASURED = Path(__file__).resolve().parent / "net_delay.json"
BLOCK = "net-delay-table"
SCENARIO = "triangle_wind"
FLIGHT_S = 15.0  # [s]: 10 s in the metrics' window (after start_s = 5 s)
DELAYS_MS = (0, 10, 20, 50, 100)
CASES = (("consensus-LADRC", "consensus", None), ("decentralised PD", "decentralised", "pd"))


def fly_row(label: str, coupling: str, controller: str | None, delay_ms: float,
            tmp: Path) -> dict:
    """One real-time launch through relays that delay every state ``delay_ms``."""
    if str(ROOT / "tests") not in sys.path:
        sys.path.insert(0, str(ROOT / "tests"))
    from net.flight import fly
    from net.relay import Faults

    from swarm.analysis.rundir import read_run
    from swarm.scenario import load_scenario, scenario_to_toml

    s = replace(load_scenario(ROOT / "scenarios" / f"{SCENARIO}.toml"), duration_s=FLIGHT_S)
    path = tmp / "scenario.toml"
    path.write_text(scenario_to_toml(s))
    flags = ("--realtime", "--coupling", coupling,
             *(() if controller is None else ("--controller", controller)))
    flown = fly(path, tmp, faults=lambda _i: Faults(delay_s=delay_ms / 1e3),
                launch_args=flags, agent_args=flags)
    run = read_run(flown.out)
    drones = run.manifest["drones"]
    followers = [d for i, d in drones.items() if int(i) != s.formation.leader]
    return {"controller": label, "coupling": coupling, "kind": controller or "ladrc",
            "delay_ms": delay_ms, "status": run.manifest["status"],
            "rms_formation_error_m": run.metrics["swarm"]["rms_formation_error_m"],
            "max_formation_error_m": run.metrics["swarm"]["max_formation_error_m"],
            "message_delay_median_s": max(d["message_delay_s"]["median"] for d in followers),
            "deadline_misses": sum(d["deadline_misses"] for d in drones.values())}


def measure(delays_ms: tuple[float, ...] = DELAYS_MS) -> dict:
    if str(ROOT / "bench") not in sys.path:
        sys.path.insert(0, str(ROOT / "bench"))
    from machine import facts  # (bench/machine.py: what every --json output carries)

    rows = []
    for label, coupling, controller in CASES:
        for delay in delays_ms:
            with tempfile.TemporaryDirectory() as tmp:
                rows.append(fly_row(label, coupling, controller, delay, Path(tmp)))
            print(f"{label} at {delay:g} ms: {rows[-1]['rms_formation_error_m']:.4f} m RMS",
                  file=sys.stderr, flush=True)
    return {"command": "python docs/net_delay_table.py --measure", "machine": facts(),
            "scenario": SCENARIO, "flight_s": FLIGHT_S, "rows": rows}


def table(measured: dict) -> str:
    """The Markdown table of :func:`measure`'s JSON: one row a delay, a column pair a
    controller."""
    rows = measured["rows"]
    delays = sorted({r["delay_ms"] for r in rows})
    head = "| link delay [ms] | " + " | ".join(
        f"{label} RMS / max [m]" for label, _, _ in CASES) + " |"
    lines = [head, "| ---: |" + " ---: |" * len(CASES)]
    for d in delays:
        cells = []
        for label, _, _ in CASES:
            r = next(r for r in rows if r["controller"] == label and r["delay_ms"] == d)
            cells.append(f"{cell(r['rms_formation_error_m'])} / "
                         f"{cell(r['max_formation_error_m'])}")
        lines.append(f"| {d:g} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--measure", action="store_true",
                   help="fly every row and print the JSON (root; a few minutes)")
    p.add_argument("--delays", default=",".join(map(str, DELAYS_MS)),
                   help="with --measure: comma-separated delays [ms]")
    p.add_argument("--write", action="store_true", help="replace the table in README.md")
    ns = p.parse_args()
    if ns.measure:
        from swarm.analysis.rundir import dumps

        print(dumps(measure(tuple(float(x) for x in ns.delays.split(",")))))
        return
    body = table(readme_blocks.measured(MEASURED))
    if ns.write:
        readme_blocks.write({BLOCK: body})
    print(body)


if __name__ == "__main__":
    main()
