"""Compile the engine's kernels once, before anything waits on them.

numba compiles a kernel on its first call and keeps the machine code in its on-disk
cache (the folder :mod:`swarm` picks per source hash, under ``XDG_CACHE_HOME``). A
first call on a cold cache compiles for tens of seconds; a later one in any process
loads the code in well under a second. A drone process that compiled while its
neighbours waited on it would stall a lock-step run, and three drone processes
compiling the same kernels at once would take three times the CPU. So:

- ``swarm launch`` compiles what a drone flies in its own process, with a progress
  line, before it starts the drones (:func:`ensure`);
- each drone process then loads, before it says it is alive, every kernel it may need,
  as the leader and as a follower (a follower may take over the lead), so nothing
  compiles after the start (:func:`warm_drone`);
- ``swarm run`` compiles the in-process engine the same way, and ``swarm warmup`` all
  of it on demand, the PettingZoo environment included (its step,
  :func:`swarm.env.formation_v0.warm`, joins these in the command line: the
  environment sits above the engine).

Which parts have been compiled for this source is kept as marker files beside numba's
cache: they decide only whether the progress line is shown.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import NamedTuple, TextIO

import numpy as np

from swarm.engine.sim import DroneSet, simulate
from swarm.formation.consensus import Coupling
from swarm.formation.references import References
from swarm.formation.steering import Steering
from swarm.scenario import Scenario
from swarm.setpoints import Setpoint, SetpointKind


class Step(NamedTuple):
    """A part to compile: what it is (the progress line), and what loads it."""

    label: str
    load: Callable[[], None]


def cache_folder() -> Path:
    """numba's cache folder for this source (set by :mod:`swarm` on import)."""
    return Path(os.environ["NUMBA_CACHE_DIR"])


def _marker(part: str) -> Path:
    return cache_folder() / "warm" / part


def is_warm(part: str) -> bool:
    """Whether ``part`` has been compiled into this source's cache before."""
    return _marker(part).exists()


def warm_drone(scenario: Scenario, coupling: Coupling = "consensus",
               kind: str | None = None) -> None:
    """Load (compiling if need be) what a drone process of ``scenario`` calls: its plant
    and flight controller (``kind``, default the scenario's), and its references as the
    leader and as a follower, under ``coupling``, and steered. A throwaway drone of each
    role flies one exchange period (the leader steered: a setpoint to stay put)."""
    ctrl = scenario.controller if kind is None else replace(scenario.controller, kind=kind)
    n, leader = len(scenario.drones), scenario.leader_index
    roles = [leader, *[i for i in range(n) if i != leader][:1]]
    heard = np.ones(n, dtype=np.bool_)
    stay = Setpoint(0, scenario.formation.leader, SetpointKind.VELOCITY, (0.0, 0.0, 0.0))
    refs = References(scenario, coupling, steering=Steering(scenario, [stay]))
    for index in roles:
        one = DroneSet([scenario], [ctrl], rows=[(0, index)])
        kin = np.repeat(one.exchanged(), n, axis=0)  # (every drone heard, at one place)
        traj, mode, base = refs.row(index, 0, scenario.comm_every, kin, heard,
                                    refs.frame_headings(0))
        one.advance(traj[None], mode, base)


def warm_engine(scenario: Scenario, coupling: Coupling = "consensus",
                kind: str | None = None) -> None:
    """Load what ``swarm run`` calls: the in-process engine flies ``scenario`` for its
    shortest valid time (one log period and one exchange period, whichever is longer),
    without its ``[[loss]]`` (which would fall past that end)."""
    ticks = max(scenario.comm_every, scenario.log_every)
    simulate(replace(scenario, duration_s=ticks * scenario.dt_s, losses=()), kind=kind,
             coupling=coupling)


def steps(scenario: Scenario, coupling: Coupling = "consensus",
          kind: str | None = None) -> dict[str, Step]:
    """The engine's parts for ``scenario``: ``drone`` (what a drone process flies) and
    ``engine`` (what ``swarm run`` flies)."""
    return {
        "drone": Step("a drone process: plant, flight controllers, references as leader "
                      "and follower", lambda: warm_drone(scenario, coupling, kind)),
        "engine": Step("the in-process engine", lambda: warm_engine(scenario, coupling, kind)),
    }


def ensure(parts: Sequence[str], scenario: Scenario, coupling: Coupling = "consensus",
           kind: str | None = None, out: TextIO | None = None) -> float:
    """Load the engine's ``parts`` (of :func:`steps`) for ``scenario``; see
    :func:`compile_once`."""
    known = steps(scenario, coupling, kind)
    return compile_once({p: known[p] for p in parts}, out)


def compile_once(parts: Mapping[str, Step], out: TextIO | None = None) -> float:
    """Load ``parts``; where a part was never compiled for this source, say so on ``out``
    (default stderr) with a line a stage and the time each took. Returns the seconds it
    all took."""
    out = sys.stderr if out is None else out
    cold = [p for p in parts if not is_warm(p)]
    t0 = time.perf_counter()
    if cold:
        print(f"swarm: compiling the flight kernels, once per install "
              f"(cached in {cache_folder()}):", file=out, flush=True)
    for part, step in parts.items():
        if part not in cold:
            step.load()
            continue
        with _Ticker(out, f"  {step.label}") as ticker:
            step.load()
            ticker.done()
        _marker(part).parent.mkdir(parents=True, exist_ok=True)
        _marker(part).touch()
    took = time.perf_counter() - t0
    if cold:
        print(f"  compiled in {took:.1f} s", file=out, flush=True)
    return took


class _Ticker:
    """``label ... 12 s``: on a terminal, counted up every second while the work runs;
    elsewhere (a log, CI), one line when it ends."""

    def __init__(self, out: TextIO, label: str) -> None:
        self.out, self.label = out, label
        self.t0 = time.perf_counter()
        self._stop = threading.Event()
        self._live = bool(getattr(out, "isatty", lambda: False)())
        self._thread = threading.Thread(target=self._tick, daemon=True)

    def __enter__(self) -> _Ticker:
        if self._live:
            self._thread.start()
        return self

    def _tick(self) -> None:
        while not self._stop.wait(1.0):
            self._write("\r")

    def _write(self, lead: str, end: str = "") -> None:
        took = time.perf_counter() - self.t0
        self.out.write(f"{lead}{self.label} ... {took:.0f} s{end}")
        self.out.flush()

    def done(self) -> None:
        self._stop.set()
        if self._live:
            self._thread.join()
        self._write("\r" if self._live else "", "\n")

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
