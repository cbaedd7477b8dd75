"""A launch across network namespaces, every byte through the fault relay.

::

    namespace 0: swarm launch (a Zenoh router, listening on 10.a.0.2:7447)
        ^
        |  (no route between namespaces: only through the root namespace's relays)
    root namespace: one Relay per drone, on 10.a.k.1, to 10.a.0.2:7447
        ^
    namespace k (k = 1..N): swarm agent for the scenario's (k-1)-th drone, a Zenoh
        client connected to its relay

Why a router and clients: Zenoh peers learn each other's locators by gossip and then
connect directly, which here would bypass the relays (or fail: a peer's default
locator is its own namespace's loopback). Clients talk only to their router, so every
state a drone sends crosses its own relay on the way up and the receiver's on the way
down. The faults sit on the way up only (:attr:`Faults` ``up``): every drone-to-drone
state then crosses exactly one faulty hop, and "a 20 ms link" is 20 ms from sender to
receiver; the way down (the router's fan-out, and its control messages) is clean.

A launch with no drone of its own is ``--local ,`` (an empty list of ids). The
launcher's Zenoh runtime is given two worker threads (``ZENOH_RUNTIME``): under the
project's default for a drone process (every runtime role on one thread,
``swarm.link.transport.zenoh_bus``) a router deadlocked within a second of the start,
its clients' leases then expiring at 10 s, on loopback as through the relays.

Used by ``tests/test_netns.py`` and ``docs/net_delay_table.py``.
"""

from __future__ import annotations

import contextlib
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from net.netns import Star
from net.relay import Faults, Relay, RelayStats

ROOT = Path(__file__).resolve().parents[2]
HUB_PORT = 7447
ROUTER_RUNTIME = "(app: (worker_threads: 2))"
"""The launcher-router's ``ZENOH_RUNTIME`` (see the module docstring)."""


@dataclass
class Flight:
    """A launch in flight, for the ``during`` callback of :func:`fly`."""

    net: Star
    drone_ids: tuple[int, ...]
    out: Path  # the launcher's run directory
    agents_out: Path  # agent i writes under agents_out/<i>/drones/<i>/
    relays: dict[int, Relay]  # by drone id
    launcher_lines: list[str] = field(default_factory=list)

    def node(self, drone_id: int) -> int:
        """The namespace of a drone."""
        return 1 + self.drone_ids.index(drone_id)

    def rows(self, drone_id: int) -> int:
        """How many log rows the drone has written so far."""
        path = self.agents_out / str(drone_id) / "drones" / str(drone_id) / "state.npy"
        try:
            x = np.load(path, mmap_mode="r")[:, 0, 0]
        except (OSError, ValueError, EOFError):  # not there yet
            return 0
        return int(np.isfinite(x).sum())

    def wait_rows(self, drone_id: int, rows: int, deadline_s: float = 120.0) -> None:
        end = time.monotonic() + deadline_s
        while self.rows(drone_id) < rows:
            if time.monotonic() > end:
                raise AssertionError(f"drone {drone_id} logged {self.rows(drone_id)} rows in "
                                     f"{deadline_s} s, not {rows}; launcher said: "
                                     f"{''.join(self.launcher_lines)[-2000:]}")
            time.sleep(0.01)  # (polling the log, not synchronising)

    def partition(self, drone_id: int, seconds: float) -> tuple[float, float]:
        """Set the drone's link down for ``seconds``; the wall times [s] it went down
        and came up."""
        k = self.node(drone_id)
        down = time.time()
        self.net.set_link(k, False)
        try:
            time.sleep(seconds)  # (the fault's length: a duration, not a wait for something)
        finally:
            self.net.set_link(k, True)
        return down, time.time()


@dataclass
class Flown:
    """What :func:`fly` leaves."""

    out: Path
    launcher: str  # what the launcher printed
    launcher_code: int
    agents: dict[int, str]  # what each agent printed
    agent_codes: dict[int, int]
    relays: dict[int, RelayStats]
    during: object = None  # what the during callback returned


def fly(scenario: Path, tmp: Path, faults: Callable[[int], Faults] | None = None,
        launch_args: tuple[str, ...] = (), agent_args: tuple[str, ...] = (),
        during: Callable[[Flight], object] | None = None, timeout_s: float = 300.0) -> Flown:
    """Launch ``scenario`` with every drone in its own namespace behind a relay.

    Args:
        scenario: the scenario file.
        tmp: a folder for the run (``tmp/run``), the agents' logs and outputs.
        faults: the faults of each drone's way up, by drone id (default none); the
            relay reads them for every chunk, so ``during`` may change them.
        launch_args, agent_args: more flags for ``swarm launch`` / every ``swarm agent``
            (``--realtime`` goes in both).
        during: called with the :class:`Flight` once the agents are started; its result
            is kept in :attr:`Flown.during`.
        timeout_s: for the launch and each agent to end.
    """
    from swarm.scenario import load_scenario

    ids = load_scenario(scenario).drone_ids
    out, agents_out = tmp / "run", tmp / "agents"
    agents_out.mkdir(parents=True, exist_ok=True)
    procs: list[subprocess.Popen] = []
    with Star(len(ids) + 1) as net, contextlib.ExitStack() as stack:
        hub = (net.addr(0), HUB_PORT)
        relays = {}
        for k, i in enumerate(ids, start=1):
            up = faults(i) if faults is not None else Faults()
            relays[i] = stack.enter_context(Relay((net.gateway(k), 0), hub, up=up, seed=k))
        flight = Flight(net, ids, out, agents_out, relays)
        try:
            launcher = subprocess.Popen(
                net.exec(0, [sys.executable, "-m", "swarm.cli", "launch", str(scenario),
                             "--out", str(out), "--no-plots", "--local", ",",
                             "--mode", "router", "--listen", f"tcp/{hub[0]}:{hub[1]}",
                             *launch_args]),
                cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                start_new_session=True, env={**os.environ, "ZENOH_RUNTIME": ROUTER_RUNTIME})
            procs.append(launcher)
            run_id = _read_run_id(launcher, flight.launcher_lines)
            reader = threading.Thread(target=_drain, args=(launcher, flight.launcher_lines),
                                      daemon=True)
            reader.start()
            agents, logs = {}, {}
            for k, i in enumerate(ids, start=1):
                logs[i] = tmp / f"agent{i}.log"
                with logs[i].open("w") as f:
                    agents[i] = subprocess.Popen(
                        net.exec(k, [sys.executable, "-m", "swarm.cli", "agent",
                                     "--scenario", str(scenario), "--id", str(i),
                                     "--run-id", run_id, "--mode", "client",
                                     "--connect", f"tcp/{net.gateway(k)}:{relays[i].port}",
                                     "--out", str(agents_out / str(i)), "--probe", "0.5",
                                     *agent_args]),
                        cwd=ROOT, stdout=f, stderr=subprocess.STDOUT, start_new_session=True)
                procs.append(agents[i])
            got = during(flight) if during is not None else None
            launcher.wait(timeout=timeout_s)
            reader.join(timeout=10)
            for p in agents.values():
                p.wait(timeout=timeout_s)
        finally:
            for p in procs:  # (a failure: nothing outlives the namespaces)
                if p.poll() is None:
                    with contextlib.suppress(ProcessLookupError):
                        os.killpg(p.pid, signal.SIGKILL)
                    p.wait()
        return Flown(out, "".join(flight.launcher_lines), launcher.returncode,
                     {i: logs[i].read_text(errors="replace") for i in ids},
                     {i: p.returncode for i, p in agents.items()},
                     {i: r.stats for i, r in relays.items()}, got)


def _read_run_id(launcher: subprocess.Popen, lines: list[str]) -> str:
    assert launcher.stdout is not None
    while line := launcher.stdout.readline():
        lines.append(line)
        if m := re.search(r"^run (\S+): .*\bhub ", line):  # (the launcher's first line)
            return m.group(1)
    launcher.wait()
    raise AssertionError(f"the launch printed no run id: {''.join(lines)[-3000:]}")


def _drain(proc: subprocess.Popen, lines: list[str]) -> None:
    assert proc.stdout is not None
    for line in proc.stdout:
        lines.append(line)


def sim_time(run_events: list[dict], wall_s: float) -> float:
    """The simulated time [s] of a wall time in a real-time launch: the drones fly tick
    0 at the launcher's common start, 0.2 s after its "start" event
    (``swarm.link.launch``); good to a few milliseconds on one machine."""
    start = next(e["wall"] for e in run_events if e["kind"] == "start" and not e.get("source"))
    return wall_s - (start + 0.2)
