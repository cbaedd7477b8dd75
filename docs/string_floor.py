"""The README's table of where the chain's string gain comes from, generated.

    python docs/string_floor.py           # print the table (Markdown)
    python docs/string_floor.py --write   # replace it in README.md

``chain12_corners`` (eleven hops) in its own wind and in calm air, under the laws a
follower can fly: ``pva`` and ``pv`` (``formation.law``), decentralised PD (no coupling
at all), and, as an experiment, a *relay*: each follower tracks its talkers' estimate of
the leader's deviation from its slot instead of their own deviation, so that no drone's
disturbance reaches the drones behind it (built here with :func:`swarm.sim.fly`'s
``adjust`` hook; not a law the product offers). In calm air ``pva`` also runs with its
states exchanged at 250 Hz and 1 kHz. Per row: the string gain (the largest ratio of the
worst formation error between successive hop levels), the worst error at the first and
at the last hop, and the growth per hop (the least-squares slope of the worst error
against the hop level; the string gain is "-" where the errors are round-off).
``tests/test_readme.py``
checks that README.md holds this table, to the printed digits, and what the README says
of it.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import readme_blocks

from swarm import consensus
from swarm.references import REF_CONSENSUS, References
from swarm.report import formation_metrics
from swarm.scenario import Scenario, load_scenario
from swarm.sim import DroneSet, RunResult, fly, simulate
from swarm.slots import slots_kernel

ROOT = Path(__file__).resolve().parent.parent
BLOCK = "string-floor"  # its name in README.md (readme_blocks)
# Identical drones in identical air fly identical errors: a formation error below this is
# round-off, and a ratio of two of them no string gain ("-") [m].
ROUND_OFF_M = 1e-6


def relay(s: Scenario) -> RunResult:
    """``s`` flown by followers that track a relayed estimate of the leader's deviation
    ``(D, D', D'')``: the leader publishes its own, a follower its last estimate carried
    to the exchange at constant acceleration, and each follower averages its talkers'."""
    drones, ref = DroneSet([s]), References(s)
    n, leader = len(s.drones), ref.graph.leader
    w, has = consensus.weights(ref.graph, None)
    period = s.comm_every * s.dt_s
    estimate = np.full((n, 9), np.nan)

    def adjust(step: int, mode: np.ndarray, base: np.ndarray) -> None:
        slots = np.empty((n, 9))
        slots_kernel(ref.trajectory_rows(step, 1)[0], ref._rel, slots)
        own = drones.exchanged() - slots
        told = own.copy()  # the leader (and a follower before its first estimate)
        for j in range(n):
            e = estimate[j]
            if j != leader and np.isfinite(e[0]):
                told[j, 0:3] = e[0:3] + e[3:6] * period + 0.5 * e[6:9] * period**2
                told[j, 3:6] = e[3:6] + e[6:9] * period
                told[j, 6:9] = e[6:9]
        heard = w @ told
        for i in ref.graph.followers():
            if has[i] and mode[i] == REF_CONSENSUS:
                estimate[i] = base[i, 3:12] = heard[i]

    fly(drones, [ref], adjust)
    return RunResult(s, "relay", drones.logs, drones.sat_steps.copy())


def rows() -> list[tuple[str, str, dict]]:
    """``(air, law, swarm metrics)`` per row of the table."""
    s = load_scenario(ROOT / "scenarios" / "chain12_corners.toml")
    calm = replace(s, wind=replace(s.wind, mean_speed_mps=0.0, turbulence="none", gusts=()))

    def law(sc: Scenario, name: str) -> Scenario:
        return replace(sc, formation=replace(sc.formation, law=name))

    runs = []
    for air, sc in (("the scenario's", s), ("calm", calm)):
        runs += [(air, "pva", simulate(sc)), (air, "pv", simulate(law(sc, "pv"))),
                 (air, "relay (experiment)", relay(sc)),
                 (air, "decentralised PD", simulate(sc, kind="pd", coupling="decentralised"))]
    runs += [("calm", f"pva, exchanges at {hz:g} Hz", simulate(replace(calm, comm_hz=hz)))
             for hz in (250.0, 1000.0)]
    return [(air, name, formation_metrics(r)["swarm"]) for air, name, r in runs]


def by_hop(m: dict) -> tuple[np.ndarray, np.ndarray]:
    """Hop levels and the worst formation error at each [m]."""
    levels = m["max_formation_error_by_hop_m"]
    return np.array([int(k) for k in levels]), np.array(list(levels.values()))


def growth_per_hop_m(m: dict) -> float:
    """The least-squares slope of the worst formation error against the hop [m/hop]."""
    hops, worst = by_hop(m)
    return float(np.polyfit(hops, worst, 1)[0])


def table(got: list[tuple[str, str, dict]]) -> str:
    """The Markdown table of :func:`rows`."""
    lines = ["| air | followers fly | string gain | worst error, hop 1 [mm] "
             "| worst error, hop 11 [mm] | growth per hop [mm] |",
             "| --- | --- | ---: | ---: | ---: | ---: |"]
    for air, name, m in got:
        _, worst = by_hop(m)
        meaningless = m["string_gain"] is None or worst.min() < ROUND_OFF_M
        gain = "-" if meaningless else f"{m['string_gain']:.2f}"
        lines.append(f"| {air} | {name} | {gain} | {1e3 * worst[0]:.1f} | "
                     f"{1e3 * worst[-1]:.1f} | {1e3 * growth_per_hop_m(m):.2f} |")
    return "\n".join(lines)


def main() -> None:
    readme_blocks.main(__doc__, lambda: {BLOCK: table(rows())})

if __name__ == "__main__":
    main()
