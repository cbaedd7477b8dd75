"""Benchmark: drone-steps per second of the in-process engine (physics + full cascade).

    python bench/engine.py [--json]   # NUMBA_NUM_THREADS=2 python bench/engine.py, ...

Prints a table for N = 1, 3, 100, 10 000 hovering drones at 1 kHz (no wind, so the
figure is the model and the controllers; each the best of three runs, the three columns
interleaved): the serial kernel (what a drone set with a Python controller runs), and
the parallel one on one thread and on all of numba's (``NUMBA_NUM_THREADS``), whatever
the drone count (``DroneSet.threads`` takes all threads from
``swarm.engine.sim.PARALLEL_MIN_DRONES`` drones, one below). Then
``simulate(triangle_wind)`` (three drones, turbulence and gusts, an exchange every 20
ticks, on one thread) beside the plain three-drone figure on one thread, with the share
of its time spent outside the compiled exchange loop and the wind's share of that loop,
the cost of the safety filter between drones (``formation.safety = "cbf"``) a
drone-step, on chain12_corners (12 drones that never come close: the compiled loop's
check alone) and on reconfigure_swap (6 drones whose paths cross: the filter's QPs),
each against the same scenario without it, interleaved; and the wall time of a whole
``swarm run`` process. Compile time is excluded (the numba
cache is warmed first). A benchmark, not a test: it prints figures and never fails on a
slow machine. ``--json`` prints the same figures as one strict JSON object instead (the
machine's facts beside them; each key names its unit).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numba
import numpy as np
from machine import facts

import swarm.engine.sim as sim
from swarm.analysis.rundir import dumps
from swarm.engine.sim import DroneSet, fly, simulate
from swarm.engine.warmup import warm_drone
from swarm.formation.references import N_BASE, REF_TRAJECTORY, References
from swarm.formation.trajectory import N_TRAJ
from swarm.scenario import DroneSpec, Formation, Scenario, load_scenario

ROOT = Path(__file__).resolve().parent.parent


def drone_steps_per_second(n: int, steps: int, threads: int) -> float:
    """Hovering drones at (0, 0, 5), one advance over ``steps - 1`` ticks on ``threads``
    threads of the parallel kernel (0: the serial kernel, the Python kinds')."""
    base = load_scenario(ROOT / "scenarios" / "paper_step.toml")
    drones = tuple(DroneSpec(id=i, initial_position_m=(2.0, 1.0, 0.0)) for i in range(n))
    s = replace(base, drones=drones, duration_s=steps * base.dt_s, log_hz=10.0,
                formation=Formation(leader=0, pinned=tuple(range(1, n))))
    ds = DroneSet([s])
    ds.parallel_threads = threads
    traj = np.zeros((1, steps, N_TRAJ))
    traj[:, :, 2] = 5.0  # hover at (0, 0, 5)
    mode = np.full(n, REF_TRAJECTORY)
    base_rows = np.zeros((n, N_BASE))
    ds.advance(traj[:, :1], mode, base_rows)  # warm (loads the cached machine code)
    t0 = time.perf_counter()
    ds.advance(traj[:, 1:], mode, base_rows)
    return n * (steps - 1) / (time.perf_counter() - t0)


def formation_rate(s: Scenario, repeats: int = 3) -> tuple[float, float, float]:
    """``simulate(s)``'s best drone-steps/s over ``repeats`` runs; the share of
    :func:`swarm.engine.sim.fly`'s time outside the compiled exchange loop
    (:func:`swarm.engine.loops.fly_kernel`: the trajectory rows, the calls); the share of that
    loop's time the wind takes (the same run without wind, timed the same way)."""
    warm_drone(s)
    simulate(replace(s, duration_s=0.1))

    def timed(sc: Scenario) -> tuple[float, float]:
        inner = sim.fly_kernel  # (the name swarm.engine.sim's fly calls)
        spent = [0.0]

        def kernel(*args: object) -> tuple[int, int, int]:
            t = time.perf_counter()
            out = inner(*args)
            spent[0] += time.perf_counter() - t
            return out

        drones = DroneSet([sc])
        sim.fly_kernel = kernel
        try:
            t0 = time.perf_counter()
            fly(drones, [References(sc)])
            return time.perf_counter() - t0, spent[0]
        finally:
            sim.fly_kernel = inner

    walls = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        simulate(s)
        walls.append(time.perf_counter() - t0)
    total, kernel = min(timed(s) for _ in range(repeats))
    calm = replace(s, wind=replace(s.wind, mean_speed_mps=0.0, turbulence="none",
                                   gusts=()))
    _, kernel_calm = min(timed(calm) for _ in range(repeats))
    rate = len(s.drones) * s.steps / min(walls)
    return rate, 1.0 - kernel / total, 1.0 - kernel_calm / kernel


def safety_cost(s: Scenario, repeats: int = 3) -> dict:
    """``simulate(s)``'s best wall time with the safety filter and without it (interleaved
    ``repeats`` times), and the filter's cost a drone-step: their ratio less one."""
    runs = {k: replace(s, formation=replace(s.formation, safety=k)) for k in ("none", "cbf")}
    for sc in runs.values():
        simulate(replace(sc, duration_s=0.1))  # (warm)
    best = dict.fromkeys(runs, np.inf)
    for _ in range(repeats):
        for k, sc in runs.items():
            t0 = time.perf_counter()
            simulate(sc)
            best[k] = min(best[k], time.perf_counter() - t0)
    return {"drones": len(s.drones), "without_s": best["none"], "with_s": best["cbf"],
            "cost_fraction": best["cbf"] / best["none"] - 1.0}


def main(as_json: bool = False) -> dict:
    """Measure, print the table (or the JSON object), return the figures."""
    say = (lambda _line: None) if as_json else (lambda line: print(line, flush=True))
    threads = numba.get_num_threads()
    say(f"drone-steps/s of hovering drones; serial: the kernel of the Python kinds; "
        f"parallel kernel on 1 and on {threads} threads (NUMBA_NUM_THREADS)")
    say(f"{'drones':>7} {'serial':>11} {'1 thread':>11} {f'{threads} threads':>11} "
        f"{'ratio':>6} {'x real time (1 kHz, 1 thread)':>30}")
    hover, plain3 = [], 0.0
    for n, steps in ((1, 40001), (3, 20001), (100, 2001), (10_000, 101)):
        best = [0.0, 0.0, 0.0]
        for _ in range(3):  # interleaved, so that a burst of load meets every column alike
            for k, th in enumerate((0, 1, threads)):
                best[k] = max(best[k], drone_steps_per_second(n, steps, th))
        serial, one, many = best
        plain3 = one if n == 3 else plain3
        hover.append({"drones": n, "steps": steps, "serial_drone_steps_per_s": serial,
                      "one_thread_drone_steps_per_s": one,
                      "all_threads_drone_steps_per_s": many,
                      "all_over_one_thread_ratio": many / one,
                      "one_thread_real_time_x": one / n / 1000})
        say(f"{n:>7} {serial:>11,.0f} {one:>11,.0f} {many:>11,.0f} {many / one:>6.2f} "
            f"{one / n / 1000:>30,.1f}")
    tri = load_scenario(ROOT / "scenarios" / "triangle_wind.toml")
    rate, python_share, wind_share = formation_rate(tri)
    say(f"simulate(triangle_wind): {rate:,.0f} drone-steps/s, against {plain3:,.0f} for "
        f"3 hovering drones without wind (one advance); {python_share:.0%} of its time "
        f"outside the compiled loop, and the wind {wind_share:.0%} of the loop's")
    safety = {}
    for name in ("chain12_corners", "reconfigure_swap"):
        c = safety[name] = safety_cost(load_scenario(ROOT / "scenarios" / f"{name}.toml"))
        say(f"safety filter on {name} ({c['drones']} drones): {c['with_s']:.2f} s against "
            f"{c['without_s']:.2f} s without, {c['cost_fraction']:+.0%} a drone-step")
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "swarm.cli", "run", "scenarios/paper_step.toml",
                    "--no-plots", "--out", "/tmp/bench-engine-run"], cwd=ROOT, check=True,
                   capture_output=True)
    run_s = time.perf_counter() - t0
    say(f"whole 'swarm run scenarios/paper_step.toml --no-plots' process: "
        f"{run_s:.2f} s (imports included)")
    result = {"command": "python bench/engine.py --json", "machine": facts(numba_threads=True),
              "hover": hover,
              "triangle_wind": {"drone_steps_per_s": rate,
                                "calm_three_drones_drone_steps_per_s": plain3,
                                "outside_compiled_loop_fraction": python_share,
                                "wind_fraction_of_loop": wind_share},
              "safety_filter": safety, "swarm_run_paper_step_wall_s": run_s}
    if as_json:
        print(dumps(result))
    return result


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", action="store_true", help="print one JSON object")
    main(p.parse_args().json)
