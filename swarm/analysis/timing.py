"""The measured cost of one control update: the kernel a drone runs every tick, timed in
a compiled loop on one drone hovering at its reference.

It is what ``swarm compare --controllers`` reports as the cost per control step and
what ``bench/controllers.py`` prints. The figure includes the outer loop and the
allocation, so kinds differ by their inner loops (and ``mpc`` by its QP, amortised over
its rate). On a shared machine the figures move 20-40 % within minutes: compare kinds
measured in the same run.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numba
import numpy as np

from swarm.control.cascade import cascade_kernel
from swarm.control.layout import N_REF, TARGET
from swarm.scenario import Scenario


@numba.njit(cache=True)
def _loop(x: np.ndarray, ref: np.ndarray, c: np.ndarray, g: np.ndarray, p: np.ndarray,
          dt: float, calls: int) -> float:
    w, u, d, tgt = np.empty(4), np.empty(4), np.empty(4), np.empty(TARGET)
    acc = 0.0
    for _ in range(calls):
        cascade_kernel(x, ref, c, g, p, dt, w, u, d, tgt)
        acc += w[0]
    return acc


def hover_drone(scenario: Scenario, kind: str) -> tuple:
    """One drone of ``scenario`` flying ``kind``, at rest at 5 m with its reference there:
    ``(drones, x, ref)`` (the drone set keeps a Python kind's instance alive)."""
    from swarm.engine.sim import DroneSet

    s = replace(scenario, drones=(replace(scenario.drones[0],
                                          initial_position_m=(0.0, 0.0, 5.0)),),
                formation=replace(scenario.formation, leader=scenario.drones[0].id,
                                  edges=(), pinned=(), successor=-1))
    drones = DroneSet([s], [replace(s.controller, kind=kind)])
    ref = np.zeros(N_REF)
    ref[2] = 5.0
    return drones, drones.x[0].copy(), ref


def measure(scenario: Scenario, kind: str, calls: int = 20000, repeat: int = 3) -> dict:
    """The mean time of one control update over ``calls``, in ``repeat`` runs after a
    warm-up: ``{"best_us", "median_us", "qp"}`` (``qp``: a Python part's stats over the
    timed runs, the mpc kind's solve times; else None)."""
    drones, x, ref = hover_drone(scenario, kind)
    c, g, p = drones.c[0].copy(), drones.g[0], drones.p[0]
    _loop(x, ref, c, g, p, scenario.dt_s, max(calls // 10, 10))  # compile or load; warm up
    parts = [lp for lp in drones.python_loops.values() if hasattr(lp, "stats")]
    for lp in parts:
        lp.solve_s.clear()  # (only the timed runs' solves)
    per_us = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        _loop(x, ref, c, g, p, scenario.dt_s, calls)
        per_us.append((time.perf_counter() - t0) / calls * 1e6)
    return {"best_us": min(per_us), "median_us": float(np.median(per_us)),
            "qp": parts[0].stats() if parts else None}


def update_us(scenario: Scenario, kind: str, calls: int = 20000, repeat: int = 3) -> float:
    """The best over ``repeat`` runs of the mean time of one control update [us]."""
    return measure(scenario, kind, calls, repeat)["best_us"]
