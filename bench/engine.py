"""Benchmark: drone-steps per second of the in-process engine (physics + full cascade).

    python bench/engine.py

Prints a table for N = 1, 3, 100, 10 000 drones at 1 kHz (no wind, so the figure is the
model and the controllers), then the wall time of a whole ``swarm run`` process.
Compile time is excluded (the numba cache is warmed first). A benchmark, not a test: it
prints figures and never fails on a slow machine.
"""

from __future__ import annotations

import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from swarm.references import N_BASE, REF_TRAJECTORY
from swarm.scenario import DroneSpec, Formation, load_scenario
from swarm.sim import DroneSet
from swarm.trajectory import N_TRAJ

ROOT = Path(__file__).resolve().parent.parent


def drone_steps_per_second(n: int, steps: int) -> float:
    base = load_scenario(ROOT / "scenarios" / "paper_step.toml")
    drones = tuple(DroneSpec(id=i, initial_position_m=(2.0, 1.0, 0.0)) for i in range(n))
    s = replace(base, drones=drones, duration_s=steps * base.dt_s, log_hz=10.0,
                formation=Formation(leader=0, pinned=tuple(range(1, n))))
    ds = DroneSet([s])
    traj = np.zeros((1, steps, N_TRAJ))
    traj[:, :, 2] = 5.0  # hover at (0, 0, 5)
    mode = np.full(n, REF_TRAJECTORY)
    base = np.zeros((n, N_BASE))
    ds.advance(traj[:, :1], mode, base)  # warm (loads the cached machine code)
    t0 = time.perf_counter()
    ds.advance(traj[:, 1:], mode, base)
    wall = time.perf_counter() - t0
    return n * (steps - 1) / wall


def main() -> None:
    print(f"{'drones':>7} {'drone-steps/s':>15} {'x real time (1 kHz)':>20}")
    for n, steps in ((1, 40001), (3, 20001), (100, 2001), (10_000, 101)):
        rate = drone_steps_per_second(n, steps)
        print(f"{n:>7} {rate:>15,.0f} {rate / n / 1000:>20,.1f}")
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "swarm.cli", "run", "scenarios/paper_step.toml",
                    "--no-plots", "--out", "/tmp/bench-engine-run"], cwd=ROOT, check=True,
                   capture_output=True)
    print(f"whole 'swarm run scenarios/paper_step.toml --no-plots' process: "
          f"{time.perf_counter() - t0:.2f} s (imports included)")


if __name__ == "__main__":
    main()
