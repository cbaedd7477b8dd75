"""Steps per second of formation_v0 (PettingZoo parallel, one copy) and of its batched
form (swarm.env.vector), for 3, 12 and 100 agents, at 50 Hz decisions over the
scenario's physics (1 kHz): ``python bench/env.py [--seconds S] [--json]``.

Prints, per case (the best of three windows of ``S / 3``): decisions per second,
agent-steps per second, and the share of the time spent in the engine
(``DroneSet.advance``: physics, wind, controllers); the rest is the environment's own
Python and numpy (references, observations, reward, dicts). ``--json`` prints the same
figures as one strict JSON object instead (the machine's facts beside them; each key
names its unit). A benchmark: it never fails.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np
from machine import facts

from swarm.analysis.rundir import dumps
from swarm.env.formation_v0 import FormationParallelEnv
from swarm.env.vector import FormationVectorEnv
from swarm.scenario import DroneSpec, Scenario, load_scenario

ROOT = Path(__file__).resolve().parents[1]


def grid(n: int) -> Scenario:
    """triangle_wind's vehicle, wind and circle with ``n`` drones on a 1.5 m grid, each
    follower listening to its predecessor (a chain from the leader)."""
    s = load_scenario(ROOT / "scenarios" / "triangle_wind.toml")
    side = int(np.ceil(np.sqrt(n)))
    drones = []
    for i in range(n):
        off = (-1.5 * (i // side), 1.5 * (i % side) - 0.75 * (side - 1) * (i > 0), 0.0)
        off = (0.0, 0.0, 0.0) if i == 0 else off
        drones.append(DroneSpec(id=i, initial_position_m=(6.0 + off[0], off[1], 0.0),
                                offset_m=off))
    edges = tuple((i, i - 1) for i in range(1, n))
    return dataclasses.replace(s, drones=tuple(drones),
                               formation=dataclasses.replace(s.formation, edges=edges,
                                                             successor=-1))


def _timed_engine(core: object) -> list[float]:
    """Wrap the core's DroneSet.advance to add up its time."""
    spent = [0.0]
    drones = core.drones  # type: ignore[attr-defined]
    inner = drones.advance

    def advance(*a: object) -> None:
        t = time.perf_counter()
        inner(*a)
        spent[0] += time.perf_counter() - t

    drones.advance = advance
    return spent


def _best_rate(step: object, spent: list[float], seconds: float) -> tuple[float, float]:
    """Steps per second of ``step()`` and the engine's share of the time, in the best of
    three windows of ``seconds / 3`` (this host's load comes in bursts)."""
    best = (0.0, 0.0)
    for _ in range(3):
        spent[0] = 0.0
        steps, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds / 3:
            step()  # type: ignore[operator]
            steps += 1
        wall = time.perf_counter() - t0
        best = max(best, (steps / wall, spent[0] / wall))
    return best


def single(n: int, seconds: float) -> tuple[float, float]:
    e = FormationParallelEnv(scenario=grid(n) if n != 3 else None, max_cycles=100_000)
    e.reset(seed=0)
    zero = {a: np.zeros(3, np.float32) for a in e.possible_agents}
    for _ in range(20):
        e.step(zero)
    return _best_rate(lambda: e.step(zero), _timed_engine(e.core), seconds)


def batched(n: int, copies: int, seconds: float) -> tuple[float, float]:
    v = FormationVectorEnv(copies, scenario=grid(n) if n != 3 else None, max_cycles=100_000)
    v.reset(seed=0)
    zero = np.zeros((copies, n, 3), np.float32)
    for _ in range(5):
        v.step(zero)
    return _best_rate(lambda: v.step(zero), _timed_engine(v.core), seconds)


def main(seconds: float = 3.0, as_json: bool = False) -> dict:
    """Measure every case, print the table (or the JSON object), return the figures."""
    say = (lambda _line: None) if as_json else (lambda line: print(line, flush=True))
    say("formation_v0, 50 Hz decisions, 1 kHz physics, zero corrections ('reference')")
    say(f"{'form':<10}{'agents':>7}{'copies':>7}{'decisions/s':>14}"
        f"{'agent-steps/s':>15}{'engine share':>14}")
    cases = []

    def row(form: str, n: int, copies: int, rate: float, eng: float) -> None:
        cases.append({"form": form, "agents": n, "copies": copies, "decisions_per_s": rate,
                      "agent_steps_per_s": rate * n * copies, "engine_fraction": eng})
        say(f"{form:<10}{n:>7}{copies:>7}{rate:>14,.0f}{rate * n * copies:>15,.0f}"
            f"{eng:>13.0%}")

    for n in (3, 12, 100):
        row("parallel", n, 1, *single(n, seconds))
    for n, copies in ((3, 16), (3, 64), (3, 256), (12, 64), (100, 8)):
        row("batched", n, copies, *batched(n, copies, seconds))
    result = {"command": f"python bench/env.py --seconds {seconds:g} --json",
              "machine": facts(numba_threads=True), "seconds_per_case": seconds, "cases": cases}
    if as_json:
        print(dumps(result))
    return result


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--seconds", type=float, default=3.0, help="per case")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    ns = p.parse_args()
    main(ns.seconds, ns.json)
