"""The engine on all cores: the parallel kernel flies the serial kernel's numbers to the
bit, and DroneSet picks it only where it may (never with a Python controller)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numba
import numpy as np
import pytest

from swarm.control import kinds
from swarm.references import References
from swarm.scenario import DroneSpec, Formation, load_scenario
from swarm.sim import PARALLEL_MIN_DRONES, DroneSet, fly

ROOT = Path(__file__).resolve().parent.parent
# Every compiled kind (mpc and registered kinds are Python: the serial kernel's).
COMPILED = tuple(k for k in kinds.BUILTIN if k != "mpc")


def _batch(n_scenarios: int) -> tuple[list, list]:
    """Triangles in turbulence and a gust, a seed each, the compiled kinds in turn; the
    drones of one may fly no faster than 1 m/s, so that they crash on the climb (a crash
    halts a scenario's drones: the two kernels must agree on that too)."""
    tri = load_scenario(ROOT / "scenarios" / "triangle_wind.toml")
    tri = replace(tri, duration_s=1.0, wind=replace(tri.wind, gusts=(
        replace(tri.wind.gusts[0], start_s=0.0),)))
    scenarios = [replace(tri, seed=k) for k in range(n_scenarios)]
    scenarios[3] = replace(scenarios[3], envelope=replace(tri.envelope, speed_max_mps=1.0))
    ctrls = [replace(s.controller, kind=COMPILED[k % len(COMPILED)])
             for k, s in enumerate(scenarios)]
    return scenarios, ctrls


def _fly(scenarios: list, ctrls: list, threads: int) -> DroneSet:
    drones = DroneSet(scenarios, ctrls)
    drones.parallel_threads = threads
    fly(drones, [References(s) for s in scenarios])
    return drones


def test_a_64_drone_batch_in_parallel_is_the_serial_run_to_the_bit() -> None:
    scenarios, ctrls = _batch(22)  # 66 drones
    serial = _fly(scenarios, ctrls, 0)
    parallel = _fly(scenarios, ctrls, max(2, numba.get_num_threads()))
    assert serial.threads() == 0 and parallel.threads() >= 2
    for name, a in vars(serial.logs).items():
        b = getattr(parallel.logs, name)
        assert np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True), name
    for name in ("x", "c", "sat_steps", "crash_step", "crash_why"):
        a, b = getattr(serial, name), getattr(parallel, name)
        assert np.array_equal(a, b, equal_nan=a.dtype.kind == "f"), name
    assert np.abs(np.nan_to_num(serial.logs.wind)).max() > 1.0
    assert sorted({int(serial.widx[c["row"]]) for c in serial.crashes()}) == [3]


def test_the_drone_count_picks_the_threads_within_numbas() -> None:
    base = load_scenario(ROOT / "scenarios" / "paper_step.toml")

    def hovering(n: int, kind: str = "ladrc") -> DroneSet:
        drones = tuple(DroneSpec(id=i, initial_position_m=(0.0, float(i), 0.0))
                       for i in range(n))
        s = replace(base, drones=drones, formation=Formation(leader=0,
                                                             pinned=tuple(range(1, n))))
        return DroneSet([s], [replace(s.controller, kind=kind)])

    outer = numba.get_num_threads()
    # A few drones on one thread: the serial kernel, unless numba has only one thread
    # (then the parallel kernel runs without narrowing numba's thread count).
    assert hovering(PARALLEL_MIN_DRONES - 1).threads() == (1 if outer == 1 else 0)
    assert hovering(PARALLEL_MIN_DRONES).threads() == outer
    numba.set_num_threads(1)  # as NUMBA_NUM_THREADS=1 would
    try:
        assert hovering(PARALLEL_MIN_DRONES - 1).threads() == 1
        assert hovering(PARALLEL_MIN_DRONES).threads() == 1
    finally:
        numba.set_num_threads(outer)


@pytest.mark.parametrize("n", [1, PARALLEL_MIN_DRONES])
def test_a_python_controller_always_gets_the_serial_kernel(n: int) -> None:
    kinds.load_module(str(ROOT / "docs" / "user_controller.py"))
    base = load_scenario(ROOT / "scenarios" / "paper_step.toml")
    drones = tuple(DroneSpec(id=i, initial_position_m=(0.0, float(i), 0.0))
                   for i in range(n))
    s = replace(base, drones=drones, duration_s=0.1,
                formation=Formation(leader=0, pinned=tuple(range(1, n))))
    for kind in ("plain_pd", "mpc"):
        ds = DroneSet([s], [replace(s.controller, kind=kind)])
        ds.parallel_threads = 2  # asked for, refused
        assert ds.threads() == 0, kind
