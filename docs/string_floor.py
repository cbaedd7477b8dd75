"""The README's tables of where the chain's string gain comes from, generated.

    python docs/string_floor.py           # print the tables (Markdown)
    python docs/string_floor.py --write   # replace them in README.md

``chain12_corners`` (eleven hops) in its own wind and in calm air, under the laws a
follower can fly: ``pva`` and ``pv`` (``formation.law``), decentralised LADRC and PD (no
coupling at all), and, as an experiment, a *relay*: each follower tracks its talkers'
estimate of the leader's deviation from its slot instead of their own deviation, so that
no drone's disturbance reaches the drones behind it (built here with
:func:`swarm.engine.sim.fly`'s ``adjust`` hook; not a law the product offers). In the wind, a
follower that hears the leader itself at every tick (a star graph exchanging at
``1 / dt_s``: the most a follower can know of the leader), its errors grouped by the
chain's hops. In calm air ``pva`` also runs with its states exchanged at 250 Hz and
1 kHz. Per row: the string gain (the largest ratio of the worst formation
error between successive hop levels), the worst error at the first and at the last hop,
and the growth per hop (the least-squares slope of the worst error against the hop
level; the string gain is "-" where the errors are round-off).

A second table (block ``string-seeds``) flies the chain in the scenario's wind under
other seeds: per seed the string gain of ``pva``, of hearing the leader at every tick,
and of the air itself (:func:`air_gain`: the same ratio taken of the worst horizontal
difference between the air a drone meets and the air the leader meets at that moment).

``tests/test_readme.py`` checks that README.md holds both tables, to the printed digits,
and what the README says of them.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import readme_blocks

from swarm.analysis.report import formation_metrics, string_stability
from swarm.engine.sim import DroneSet, RunResult, fly, simulate
from swarm.formation import consensus
from swarm.formation.consensus import hops
from swarm.formation.references import REF_CONSENSUS, References
from swarm.formation.slots import slots_kernel
from swarm.scenario import Scenario, load_scenario

ROOT = Path(__file__).resolve().parent.parent
BLOCK = "string-floor"  # its name in README.md (readme_blocks)
SEEDS_BLOCK = "string-seeds"
SEEDS = (1, 2, 3, 4)  # besides the scenario's own
HEARING_THE_LEADER = "every follower hears the leader each tick"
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


def chain_hops(s: Scenario) -> np.ndarray:
    """Each drone's hops from the leader in ``s``'s own graph ``(N,)``."""
    return hops(consensus.build_graph(s))


def by_chain(s: Scenario, r: RunResult) -> dict:
    """The string figures of run ``r`` (of ``s`` or of ``s`` with another graph),
    its drones grouped by their hops in ``s``'s graph."""
    per = formation_metrics(r)["drones"]
    return string_stability({int(i): d["max_formation_error_m"] for i, d in per.items()},
                            chain_hops(s))


def hearing_the_leader(s: Scenario) -> RunResult:
    """``s`` with every follower hearing the leader at every tick."""
    leader, n = s.leader_index, len(s.drones)
    star = replace(s.formation, edges=tuple((i, leader) for i in range(n) if i != leader))
    return simulate(replace(s, formation=star, comm_hz=1.0 / s.dt_s))


def air_gain(s: Scenario, r: RunResult) -> float:
    """The string gain of the air: the largest ratio between successive hop levels of
    the worst horizontal difference between the air a drone meets and the air the leader
    meets at the same sample, after ``trajectory.start_s`` [m/s over m/s]."""
    lg = r.logs
    air = lg.wind[lg.t >= s.trajectory.start_s, :, 0:2]
    diff = np.linalg.norm(air - air[:, s.leader_index:s.leader_index + 1], axis=-1)
    worst = {i: float(diff[:, i].max()) for i in range(len(s.drones))}
    return string_stability(worst, chain_hops(s))["string_gain"]


def chain() -> Scenario:
    """The shipped chain, ``chain12_corners``."""
    return load_scenario(ROOT / "scenarios" / "chain12_corners.toml")


def rows() -> list[tuple[str, str, dict]]:
    """``(air, law, swarm metrics)`` per row of the table."""
    s = chain()
    calm = replace(s, wind=replace(s.wind, mean_speed_mps=0.0, turbulence="none", gusts=()))

    def law(sc: Scenario, name: str) -> Scenario:
        return replace(sc, formation=replace(sc.formation, law=name))

    runs = []
    for air, sc in (("the scenario's", s), ("calm", calm)):
        runs += [(air, "pva", simulate(sc)), (air, "pv", simulate(law(sc, "pv"))),
                 (air, "relay (experiment)", relay(sc)),
                 (air, "decentralised LADRC", simulate(sc, coupling="decentralised")),
                 (air, "decentralised PD", simulate(sc, kind="pd", coupling="decentralised"))]
    runs += [("calm", f"pva, exchanges at {hz:g} Hz", simulate(replace(calm, comm_hz=hz)))
             for hz in (250.0, 1000.0)]
    out = [(air, name, formation_metrics(r)["swarm"]) for air, name, r in runs]
    # beside pva: grouped by the chain's hops, not its own graph's (all one hop)
    out.insert(1, ("the scenario's", HEARING_THE_LEADER, by_chain(s, hearing_the_leader(s))))
    return out


def seed_rows() -> list[tuple[int, float, float, float]]:
    """``(seed, pva's string gain, hearing the leader's, the air's)`` for the scenario's
    seed and :data:`SEEDS`."""
    out, shipped = [], chain()
    for seed in (shipped.seed, *SEEDS):
        s = replace(shipped, seed=seed)
        pva = simulate(s)
        out.append((seed, formation_metrics(pva)["swarm"]["string_gain"],
                    by_chain(s, hearing_the_leader(s))["string_gain"], air_gain(s, pva)))
    return out


def seeds_table(got: list[tuple[int, float, float, float]]) -> str:
    """The Markdown table of :func:`seed_rows`."""
    lines = ["| seed | string gain: pva | every follower hears the leader each tick "
             "| the air |",
             "| ---: | ---: | ---: | ---: |"]
    lines += [f"| {seed} | {g:.2f} | {b:.2f} | {a:.2f} |" for seed, g, b, a in got]
    return "\n".join(lines)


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
    readme_blocks.main(__doc__, lambda: {BLOCK: table(rows()),
                                         SEEDS_BLOCK: seeds_table(seed_rows())})


if __name__ == "__main__":
    main()
