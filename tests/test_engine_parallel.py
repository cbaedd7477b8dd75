"""The engine on all cores: the parallel kernel flies the serial kernel's numbers to the
bit, and DroneSet picks it only where it may (never with a Python controller)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numba
import numpy as np
import pytest

from swarm.control import kinds
from swarm.engine.sim import PARALLEL_MIN_DRONES, DroneSet, _compiled_exchange, fly
from swarm.formation.references import References
from swarm.scenario import DroneSpec, Formation, load_scenario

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
    """The batch on ``threads`` (0: the serial kernel, which only ``advance`` runs: the
    Python exchange loop, forced by a hook, calls it)."""
    drones = DroneSet(scenarios, ctrls)
    drones.parallel_threads = threads
    fly(drones, [References(s) for s in scenarios],
        (lambda step, mode, base: None) if threads == 0 else None)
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
    # A few drones on one thread (of the parallel kernel, faster than the serial one).
    assert hovering(PARALLEL_MIN_DRONES - 1).threads() == 1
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


def _random_graph_batch() -> tuple[list, list]:
    """Three seeds of a five-drone V on corners (offsets turning with the path) whose
    graph is drawn at random: each follower hears one drone before it, some hear a
    second; not a shipped graph."""
    v5 = load_scenario(ROOT / "scenarios" / "v5_corners.toml")
    rng = np.random.default_rng(11)
    ids = v5.drone_ids
    edges = [(ids[i], ids[int(rng.integers(i))]) for i in range(1, len(ids))]
    edges += [(ids[i], ids[j]) for i in range(1, len(ids)) for j in range(1, len(ids))
              if i != j and (ids[i], ids[j]) not in edges and rng.random() < 0.3]
    s = replace(v5, duration_s=3.0, formation=replace(v5.formation, edges=tuple(edges)))
    scenarios = [replace(s, seed=k) for k in range(3)]
    return scenarios, [sc.controller for sc in scenarios]


@pytest.mark.parametrize("coupling", ["consensus", "decentralised"])
@pytest.mark.parametrize("make", [_batch, _random_graph_batch], ids=["crash", "random"])
def test_the_compiled_exchange_loop_flies_the_python_loops_numbers(make, coupling) -> None:
    """fly() compiles its exchange loop where it can; the Python loop (which an
    ``adjust`` hook forces) flies the same numbers, crashes included."""
    scenarios, ctrls = make(5) if make is _batch else make()
    runs = []
    for hook in (None, lambda step, mode, base: None):
        drones = DroneSet(scenarios, ctrls)
        refs = [References(s, coupling) for s in scenarios]
        assert _compiled_exchange(drones, refs) is not None  # (the hook alone decides)
        fly(drones, refs, hook)
        runs.append((drones, refs))
    (fast, fast_refs), (slow, slow_refs) = runs
    for name, a in vars(fast.logs).items():
        assert np.array_equal(np.asarray(a), np.asarray(getattr(slow.logs, name)),
                              equal_nan=True), name
    for name in ("x", "c", "sat_steps", "crash_step", "air", "step"):
        a, b = getattr(fast, name), getattr(slow, name)
        assert np.array_equal(a, b, equal_nan=True), name
    for r, q in zip(fast_refs, slow_refs, strict=True):
        assert np.array_equal(r._held, q._held, equal_nan=True) and r._step == q._step
    assert np.isfinite(fast.logs.state[-1]).any()
    if make is _batch:
        assert sorted({int(fast.widx[c["row"]]) for c in fast.crashes()}) == [3]
