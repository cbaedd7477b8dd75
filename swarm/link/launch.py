"""``swarm launch``: one OS process per drone over Zenoh, watched and recorded.

The launcher is a Zenoh peer that listens on loopback (a free port unless told
otherwise); every drone process connects to it and finds the others through it. It
waits until all drones are alive, starts them together, follows every drone's progress
on its monitor key (its states, at most ``MONITOR_HZ`` a second: in a mesh the launcher
stays off the per-tick state traffic, which would cost every drone a third receiver at
N = 3; in a star it hears every state its coordinator gathers anyway), watches
liveliness, and at the end writes the same run directory as ``swarm run`` (from
the drones' own ``.npy`` logs, which hold every state and survive a SIGKILL) plus the
event log. A stalled drone (no progress for ``stall_timeout_s``) or Ctrl-C ends the run
cleanly with the data kept.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import itertools
import json
import os
import secrets
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from swarm import actions, setpoints
from swarm.actions import Action
from swarm.analysis import outage, rundir
from swarm.analysis.report import write_run
from swarm.engine import warmup
from swarm.engine.logs import Logs
from swarm.engine.sim import RunResult, controller_name
from swarm.formation import consensus
from swarm.formation.consensus import Coupling
from swarm.formation.references import DECENTRALISED_NEEDS_A_PLAN, guard_totals
from swarm.formation.shapes import scheduled_losses
from swarm.link.agent_flags import DroneExit
from swarm.link.cockpit import RunControl
from swarm.link.messages import Command, ControlMessage, Flags, StateHead, StateMessage
from swarm.link.transport import Bus, Endpoints, ZenohBus, free_tcp_endpoint, logs_key
from swarm.ranges import format_ids
from swarm.scenario import Scenario, load_scenario, scenario_path


class LaunchError(RuntimeError):
    """The run could not start (a drone never came alive, say)."""


def make_run_id(name: str) -> str:
    """A run id unique to this launch: keeps concurrent runs on one machine apart."""
    safe = "".join(c if c.isalnum() or c in "-_" else "-" for c in name)[:20]
    return f"{safe}-{secrets.token_hex(4)}"


@dataclass
class Recorder:
    """What the launcher hears: every drone's newest tick and when it came. Fed by the
    monitor keys (within ``1 / MONITOR_HZ`` of a drone's last state before a loss), or
    in a star by every state the coordinator gathers."""

    last_tick: dict[int, int] = field(default_factory=dict)
    last_wall: dict[int, float] = field(default_factory=dict)
    finished: set[int] = field(default_factory=set)  # sent their last (STOPPING) state
    crashed: set[int] = field(default_factory=set)  # ... and it said CRASHED
    received: int = 0
    lock: threading.Lock = field(default_factory=threading.Lock)

    def put(self, msg: StateMessage | StateHead) -> None:
        with self.lock:
            self.received += 1
            if msg.tick >= self.last_tick.get(msg.drone_id, -1):
                self.last_tick[msg.drone_id] = msg.tick
            self.last_wall[msg.drone_id] = time.monotonic()
            if msg.flags & Flags.CRASHED:
                self.crashed.add(msg.drone_id)
            elif msg.flags & Flags.STOPPING:
                self.finished.add(msg.drone_id)


class Coordinator:
    """The star topology's hub: gathers each tick's states of every live drone and
    publishes them as one message, so a drone receives one message per tick instead of
    one per neighbour (``2 N`` deliveries a tick through the hub instead of ``N k``).
    It relays the payloads as they came, checked but not decoded. Runs on the
    transport's threads: feed it with ``bus.subscribe_state_payloads(coordinator.put)``."""

    def __init__(self, bus: Bus, expected: set[int],
                 leaves: dict[int, int] | None = None) -> None:
        self.bus, self.expected = bus, set(expected)
        # The tick from which a drone is no longer expected: a scenario's [[loss]] takes
        # it then (its last state, a normal end, says nothing to the hub).
        self.leaves = dict(leaves or {})
        self.pending: dict[int, dict[int, bytes]] = {}
        self.done: dict[int, list[bytes]] = {}  # the last few ticks, for resends
        self.lock = threading.Lock()

    def put(self, head: StateHead, payload: bytes) -> None:
        with self.lock:
            if head.tick in self.done:  # a drone missed it: send it again
                self.bus.publish_tick(head.tick, self.done[head.tick])
                return
            if self.done and head.tick < min(self.done):
                return
            self.pending.setdefault(head.tick, {})[head.drone_id] = payload
            self._flush()

    def drop(self, drone_id: int) -> None:
        with self.lock:
            self.expected.discard(drone_id)
            self._flush()

    def leave_on(self, action: Action) -> None:
        """A cockpit's loss: the drone is not expected from the action's tick on."""
        if action.kind == "lose" and action.drone_id is not None:
            with self.lock:
                self.leaves[action.drone_id] = action.tick

    def _flush(self) -> None:
        while self.pending:
            tick = min(self.pending)
            have = self.pending[tick]
            expected = {i for i in self.expected if self.leaves.get(i, tick + 1) > tick}
            if not expected <= have.keys():
                return
            payloads = [have[i] for i in sorted(have)]
            self.bus.publish_tick(tick, payloads)
            del self.pending[tick]
            self.done[tick] = payloads
            for old in [k for k in self.done if k < tick - 2]:
                del self.done[old]


@dataclass
class LaunchOptions:
    scenario: Path  # a file, or a shipped scenario's name
    out: Path | None = None
    realtime: bool = False
    endpoints: Endpoints = field(default_factory=Endpoints)
    coupling: Coupling = "consensus"
    kind: str | None = None
    local_ids: tuple[int, ...] | None = None  # drones to start here (default: all)
    topology: str = "auto"  # "mesh" | "star" | "auto" (see choose_topology)
    stall_timeout_s: float = 5.0  # from the start, which waits for every drone to load
    alive_timeout_s: float = 60.0  # from the drones' spawn, after the launcher compiled
    fetch_timeout_s: float = 20.0  # how long to wait for a remote drone's logs [s]
    plots: bool = True
    # callback(bus, scenario, run_id, control, monitor) once the bus is up (the web view);
    # control is the cockpit's RunControl, or None; monitor says where the launcher hears
    # every drone's states: on the monitor keys (a mesh), else on the state keys (a star)
    on_bus: Callable[[Bus, Scenario, str, RunControl | None, bool], object] | None = None
    controller_modules: tuple[str, ...] = ()  # each drone process imports these first
    steer: Path | None = None  # a steering.jsonl the steered drones replay
    events: Path | None = None  # an events.jsonl whose actions the drones fly (a session)
    # Lock-step under a gate the launcher moves (swarm.link.cockpit): pause, step, speed
    # and actions; the start speed (None: as fast as it goes).
    cockpit: bool = False
    speed: float | None = 1.0
    paused: bool = False  # the cockpit starts paused (at tick 0): Resume starts the flight
    # Shards: the local drones in this many processes (agents.shard), None: one each
    processes: int | None = None


STAR_ABOVE_NEIGHBOURS = 3.0
"""``auto`` picks the star when the drones have more neighbours than this on average."""


def choose_topology(s: Scenario, topology: str = "auto") -> str:
    """``"mesh"`` or ``"star"`` for lock-step. A mesh delivers each state straight to
    the sender's neighbours: N k deliveries a tick for k neighbours on average. A star
    costs 2 N deliveries and a hop through the launcher, which relays every state in
    one process. Measured with 12 drones on 2 cores (``bench/distributed.py``): in a V
    (k about 1.8) the mesh ran as fast as the star or faster; when every state went to
    every drone (k = 11, the mesh of earlier versions) the star ran twice as fast. The
    threshold between is a judgement, not a measurement."""
    if topology != "auto":
        return topology
    g = consensus.build_graph(s)
    k = sum(len(consensus.neighbours(g, i)) for i in range(g.n)) / g.n
    if s.formation.safety != "none":  # (each drone then hears every other)
        k = g.n - 1
    return "star" if k > STAR_ABOVE_NEIGHBOURS else "mesh"


def split_shards(ids: Sequence[int], processes: int) -> list[tuple[int, ...]]:
    """``ids`` in ``processes`` shards of consecutive ids, as even as they go (sizes
    differ by one at most; never an empty one): neighbours in a formation's graph are
    mostly near in id, so most of a drone's talkers are its shard mates."""
    if processes < 1:
        raise ValueError(f"processes: expected at least 1, got {processes}")
    n = min(processes, len(ids))
    bounds = [round(k * len(ids) / n) for k in range(n + 1)]
    return [tuple(ids[a:b]) for a, b in itertools.pairwise(bounds)]


def drone_command(opts: LaunchOptions, drone_ids: Sequence[int], run_id: str, hub: str,
                  out: Path, star: bool = False) -> list[str]:
    """The command line of a local drone process: one drone (``--id``), or with
    ``opts.processes`` a shard of ``drone_ids`` (``--ids``)."""
    who = (["--ids", ",".join(map(str, drone_ids))] if opts.processes is not None
           else ["--id", str(drone_ids[0])])
    cmd = [sys.executable, "-m", "agents.drone", "--scenario", str(opts.scenario),
           *who, "--run-id", run_id, "--connect", hub, "--out", str(out),
           "--stall-timeout", str(opts.stall_timeout_s * 2), "--probe", "0",
           "--serve-logs", "0"]  # (the launcher reads its own drones' logs from the disk)
    if opts.realtime:
        cmd.append("--realtime")
    if opts.kind:
        cmd += ["--controller", opts.kind]
    if star:
        cmd.append("--star")
    if opts.steer is not None:
        cmd += ["--steer", str(Path(opts.steer).resolve())]
    if opts.events is not None:
        cmd += ["--events", str(Path(opts.events).resolve())]
    cmd += ["--coupling", opts.coupling]
    # (each drone picks its own certificate, drone-<id> or shard-<ids>, or password line
    # from these)
    if opts.endpoints.tls_dir is not None:
        cmd += ["--tls", str(Path(opts.endpoints.tls_dir).resolve())]
    if opts.endpoints.auth_file is not None:
        cmd += ["--auth", str(Path(opts.endpoints.auth_file).resolve())]
    for m in opts.controller_modules:  # (a file by its absolute path: the drone's cwd may differ)
        cmd += ["--controller-module", str(Path(m).resolve()) if m.endswith(".py") else m]
    return cmd


def check_credentials(endpoints: Endpoints, ids: Iterable[int],
                      local: Iterable[int | tuple[int, ...]]) -> None:
    """Before a drone starts: with ``--tls`` the launcher's and every local process's
    certificate and key are there (a drone's, or a shard's for a process of several
    drones: ``local`` holds an id or a shard's ids each) and every drone of the run has
    a certificate, its own or a shard's (the access control knows only those); with
    ``--auth`` the same of the passwords, and a missing file is written with new ones for
    the launcher, every drone and the local shards (mode 0600).

    Raises:
        LaunchError: what is missing, naming the file.
    """
    from swarm.link.transport import security

    local, ids = list(local), sorted(ids)
    try:
        if endpoints.tls_dir is not None:
            unsigned = [g for g in local if isinstance(g, tuple) and not (
                Path(endpoints.tls_dir) / f"{security.file_stem(g)}.pem").exists()]
            if unsigned:  # (all of them at once: a launch's split is its own)
                raise ValueError(
                    f"--tls {endpoints.tls_dir}: no certificate for the shards of this "
                    f"launch (swarm certs {endpoints.tls_dir} --shards "
                    f"{' '.join(map(format_ids, unsigned))} adds them)")
            for who in [None, *local]:
                security.tls_files(endpoints.tls_dir, who)
            drones = security.certified_ids(endpoints.tls_dir)
            shards = security.certified_shards(endpoints.tls_dir)
            lacking = (f"--tls {endpoints.tls_dir}: no certificate", "swarm certs DIR "
                       "--drones IDS makes them")
        elif endpoints.auth_file is not None:
            if not Path(endpoints.auth_file).exists():
                from swarm.link.certs import write_passwords

                write_passwords(endpoints.auth_file, ids,
                                [g for g in local if isinstance(g, tuple)])
                print(f"wrote a password for the launcher and each drone to "
                      f"{endpoints.auth_file} (mode 0600)", flush=True)
            for who in [None, *local]:
                security.credentials(endpoints.auth_file, who)
            drones, shards = security.named_ids(security.read_passwords(endpoints.auth_file))
            lacking = (f"--auth {endpoints.auth_file}: no password", "a line '<id>:...' each")
        else:
            return
        missing = sorted(set(ids) - set(drones) - {i for g in shards for i in g})
        if missing:
            raise ValueError(f"{lacking[0]} for drones {missing}, neither their own nor a "
                             f"shard's ({lacking[1]})")
    except ValueError as exc:
        raise LaunchError(str(exc)) from None


def launch(opts: LaunchOptions) -> Path:
    """Run a scenario across processes; returns the run directory."""
    # Every drone reads the file the launcher read, wherever its working folder.
    opts = dataclasses.replace(opts, scenario=scenario_path(opts.scenario).resolve())
    scenario = load_scenario(opts.scenario)
    if opts.coupling == "decentralised" and scenario.formation.plan == "leader":
        raise LaunchError(f"{opts.scenario}: {DECENTRALISED_NEEDS_A_PLAN}")
    if opts.steer is not None:
        try:  # (refused here, before a drone starts, not by each drone)
            setpoints.read(opts.steer, scenario.steerable_ids)
        except ValueError as exc:
            raise LaunchError(f"--steer: {exc}") from None
    try:  # the scenario as the drones fly it: with a session's actions folded in
        replayed = [] if opts.events is None else actions.read(opts.events, scenario)
        flown = actions.amend(scenario, replayed)
    except ValueError as exc:
        raise LaunchError(f"--events: {exc}") from None
    if opts.processes is not None and opts.processes < 1:
        raise LaunchError(f"--processes: expected at least 1, got {opts.processes}")
    if opts.processes is not None and opts.topology != "auto":
        raise LaunchError(f"--topology {opts.topology}: shards (--processes) send one "
                          "message a tick to one another, neither mesh nor star")
    ids = scenario.drone_ids
    local = ids if opts.local_ids is None else opts.local_ids
    sharded = opts.processes is not None  # (shards speak to shards only: no star)
    # The local processes by their first drone's id, and the drones each flies
    shards = (split_shards(local, opts.processes) if opts.processes is not None and local
              else [(i,) for i in local])
    check_credentials(opts.endpoints, ids, shards if sharded else local)
    # Compile once, here: the drones then load the machine code from the cache.
    kernels_s = warmup.ensure(["drone"], scenario, opts.coupling, opts.kind)
    run_id = make_run_id(scenario.name)
    out = opts.out or rundir.default_run_dir(scenario.name)
    out.mkdir(parents=True, exist_ok=True)
    rundir.write_scenario(out / "scenario.toml", scenario)
    (out / "events.jsonl").unlink(missing_ok=True)  # a fresh log, also under an old --out
    events = rundir.EventLog(out / "events.jsonl")
    for a in replayed:
        events.add(**actions.as_event(scenario, a, f"replayed from {opts.events}"))
    listen = opts.endpoints.listen or (free_tcp_endpoint(protocol=opts.endpoints.protocol),)
    hub = next((ep.replace("0.0.0.0", "127.0.0.1") for ep in listen), listen[0])
    endpoints = dataclasses.replace(opts.endpoints, listen=listen, drone_id=None,
                                    shard_ids=())
    remote = [i for i in ids if i not in local]  # joined with 'swarm agent' from elsewhere
    rec = Recorder()
    star = not sharded and choose_topology(scenario, opts.topology) == "star"
    members = {group[0]: group for group in shards}
    owner = {i: first for first, group in members.items() for i in group}
    lost_at: dict[int, float] = {}
    procs: dict[int, subprocess.Popen] = {}
    logs = out / "drones"
    logs.mkdir(exist_ok=True)
    wall0 = time.time()
    with ZenohBus(run_id, endpoints) as bus:

        def on_alive(drone_id: int, alive: bool) -> None:
            if not alive and drone_id not in lost_at:
                lost_at[drone_id] = time.monotonic()
                if drone_id in rec.finished:
                    return  # a normal end
                last = rec.last_wall.get(drone_id)
                delay = None if last is None else lost_at[drone_id] - last
                why = ("it crashed (left the flight envelope)" if drone_id in rec.crashed
                       else "liveliness token gone")
                events.add("drone_lost", t=_sim_time(scenario, rec.last_tick.get(drone_id)),
                           drone_id=drone_id, detail=why, detection_delay_s=delay)
                if coordinator is not None:
                    coordinator.drop(drone_id)

        leaves = {scenario.drone_ids[i]: step // scenario.comm_every
                  for step, i in scheduled_losses(flown)}
        coordinator = (Coordinator(bus, set(ids), leaves) if star and not opts.realtime
                       else None)
        control = None
        if opts.cockpit:
            def flying() -> dict[int, int]:
                with rec.lock:
                    return {i: rec.last_tick.get(i, -1) for i in ids
                            if i not in lost_at and i not in rec.finished}

            control = RunControl(flown, bus, run_id, flying, events, speed=opts.speed,
                                 paused=opts.paused, realtime=opts.realtime)
            if coordinator is not None:
                control.on_action.append(coordinator.leave_on)
        if coordinator is None:
            bus.subscribe_monitor(rec.put)
        else:  # every state comes here anyway: the drones send no monitor copies
            def record_and_gather(head: StateHead, payload: bytes) -> None:
                rec.put(head)
                coordinator.put(head, payload)

            bus.subscribe_state_payloads(record_and_gather)
        bus.watch_alive(on_alive)
        if opts.on_bus is not None:
            opts.on_bus(bus, scenario, run_id, control, coordinator is None)
        spawned = time.time()
        for first, group in members.items():
            folder = logs / str(first)  # (a shard's output: its first drone's folder)
            folder.mkdir(exist_ok=True)
            with (folder / "stdout.log").open("w") as f:
                procs[first] = subprocess.Popen(drone_command(opts, group, run_id, hub, out,
                                                              coordinator is not None),
                                                stdout=f, stderr=subprocess.STDOUT,
                                                start_new_session=True)
        layout = ("shards " + " ".join(f"{g[0]}-{g[-1]}" if len(g) > 1 else str(g[0])
                                       for g in members.values()) if sharded
                  else "star" if coordinator else "mesh")
        print(f"run {run_id}: {len(local)} drones in {len(procs)} processes, hub {hub}, "
              f"out {out}, {layout}", flush=True)
        status, startup_s = "completed", None
        try:
            missing, dead = _wait_alive(bus, ids, procs, members, opts.alive_timeout_s)
            if missing:
                events.add("start_failed", detail=f"drones {sorted(missing)} never came "
                                                  f"alive; exited: {dead}")
                raise LaunchError(_start_failure(missing, dead, opts.alive_timeout_s, logs,
                                                 owner))
            # Real time: a common start a little ahead, so every drone has heard it by
            # then; lock-step drones start as the command arrives.
            start = time.time() + (0.2 if opts.realtime else 0.0)
            startup_s = start - spawned
            # (a cockpit's drones, and any that join, learn from it to wait at its gate)
            bus.publish_control(ControlMessage(
                run_id, Command.START_GATED if control is not None else Command.START, -1,
                0.0, start))
            if control is not None:
                control.begin()
            events.add("start", t=0.0, detail=f"{len(ids)} drones, "
                       f"{'real-time' if opts.realtime else 'lock-step'}, run {run_id}")
            status = _watch(opts, scenario, bus, run_id, rec, procs, lost_at, events, control,
                            members)
            _await_last_states(rec, remote, lost_at, opts.stall_timeout_s)
        except KeyboardInterrupt:
            status = "interrupted"
            events.add("interrupted", detail="Ctrl-C: stopping every drone")
        finally:
            if control is not None:
                control.close()
                flown = control.flown
            with contextlib.suppress(Exception):
                bus.publish_control(ControlMessage(run_id, Command.STOP, -1, 0.0, 0.0))
            _reap(procs, events, scenario, rec)
            remote_logs = {str(i): fetch_logs(bus, run_id, i, logs / str(i),
                                              opts.fetch_timeout_s) for i in remote}
            kind = opts.kind or scenario.controller.kind
            result = _assemble(flown, out, controller_name(kind, opts.coupling, len(ids)),
                               merge_events_of=ids)
            merge_steering(out, ids)
            events.add("stop", t=_sim_time(scenario, max(rec.last_tick.values(), default=0)),
                       detail=f"{status}; wall {time.time() - wall0:.2f} s, "
                              f"{rec.received} states heard")
            events.close()
            flown_events = rundir.read_events(out / "events.jsonl")
            faults = fault_summary(scenario, flown_events)
            write_run(result, out, plots=opts.plots, engine="distributed", events=[],
                      alive=np.isfinite(result.logs.state[:, :, 0]), run_id=run_id,
                      status=status, realtime=opts.realtime,
                      drones=(drones := _drone_summaries(out, ids)),
                      refused_states=refused_states(drones), wall_s=time.time() - wall0,
                      stats={"received": rec.received}, faults=faults,
                      outages=outage.outages(result, flown_events),
                      remote_logs=remote_logs, kernels_s=kernels_s, startup_s=startup_s,
                      shards=[list(g) for g in members.values()] if sharded else None)
    return out


def _wait_alive(bus: Bus, ids: Iterable[int], procs: dict[int, subprocess.Popen],
                members: dict[int, tuple[int, ...]], timeout_s: float,
                ) -> tuple[set[int], dict[int, int]]:
    """Until every drone of ``ids`` is alive, one of the local ones exited (it never
    will be), or ``timeout_s`` [s] passed: the ids still missing and, by drone, the exit
    codes of the local processes that ended (``procs`` by first drone, flying
    ``members``)."""
    end = time.monotonic() + timeout_s
    while True:
        missing = bus.wait_alive(ids, min(0.2, max(end - time.monotonic(), 0.0)))
        dead = {i: code for first, p in procs.items() if (code := p.poll()) is not None
                for i in members[first]}
        if not missing or time.monotonic() >= end or set(dead) & missing:
            return missing, dead


def _start_failure(missing: set[int], dead: dict[int, int], timeout_s: float,
                   logs: Path, owner: dict[int, int]) -> str:
    """One line on why the run could not start, with the last line a dead drone wrote
    (in its process's folder: ``owner`` gives a drone's first drone)."""
    gone = sorted(set(dead) & missing)
    if not gone:
        return (f"drones {sorted(missing)} never came alive within {timeout_s:g} s "
                f"(see {logs}/<id>/stdout.log)")
    i = gone[0]
    log = logs / str(owner.get(i, i)) / "stdout.log"
    lines = log.read_text(errors="replace").strip().splitlines()
    return (f"drone {i} exited before it came alive ({_exit_reason(dead[i])}): "
            f"{lines[-1] if lines else 'it wrote nothing'} (see {log})")


def _await_last_states(rec: Recorder, ids: list[int], lost_at: dict[int, float],
                       timeout_s: float) -> None:
    """Until every drone of ``ids`` (on other machines: no process here to wait for) has
    sent its last state, or is lost, or ``timeout_s`` [s] passed."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end and any(
            i not in rec.finished and i not in rec.crashed and i not in lost_at for i in ids):
        time.sleep(0.02)  # (polling the recorder, which the transport's threads fill)


def fetch_logs(bus: Bus, run_id: str, drone_id: int, folder: Path,
               timeout_s: float = 20.0) -> str:
    """Fetch the logs a drone on another machine serves after its run
    (``agents.drone.serve_logs``) into ``folder``, each file checked against its
    SHA-256; then tell it so. Returns ``"fetched"``, or why not (the manifest keeps it;
    ``swarm gather`` merges a copied folder later)."""
    key = logs_key(run_id, drone_id)
    end = time.monotonic() + timeout_s
    index = None
    while index is None and time.monotonic() < end:
        index = bus.fetch(f"{key}/index", min(2.0, max(end - time.monotonic(), 0.1)))
    if index is None:
        return f"missing: drone {drone_id} served no logs within {timeout_s:g} s"
    folder.mkdir(parents=True, exist_ok=True)
    for name, meta in json.loads(index).items():
        data = bus.fetch(f"{key}/file/{name}", max(end - time.monotonic(), 1.0))
        if data is None or hashlib.sha256(data).hexdigest() != meta["sha256"]:
            return f"missing: {name} did not arrive whole"
        tmp = folder / f".{name}.part"
        tmp.write_bytes(data)
        tmp.replace(folder / name)
    bus.fetch(f"{key}/bye", 2.0)
    return "fetched"


def fault_summary(s: Scenario, events: list[dict]) -> list[dict]:
    """One entry per drone lost during the run, from its events (the launcher's, and the
    cockpit's "lose" actions): ``drone_id``, ``t`` (the simulated time the launcher last
    heard of it, or the action's) [s], ``detected_in_s`` (wall time from its last state to
    the loss being seen; None if unknown), ``why``, ``was_leader`` and ``taken_over_by``
    (the successor's id, or None: a formation told to hold)."""
    out = []
    leader = s.formation.leader
    for ev in events:
        lost_live = ev["kind"] == "action" and ev.get("action") == "lose"
        if not lost_live and (ev["kind"] != "drone_lost" or ev.get("source") is not None):
            continue  # (the drones log the losses they see too; the launcher's is one)
        i = ev["drone_id"]
        crash = next((e for e in events if e["kind"] == "crashed" and e["drone_id"] == i), None)
        took = next((e["drone_id"] for e in events if e["kind"] == "leader_change"
                     and e.get("replaces") == i), None)
        out.append({"drone_id": i, "t": crash["t"] if crash else ev.get("t"),
                    "detected_in_s": ev.get("detection_delay_s"),
                    "why": crash["detail"] if crash else ev.get("detail"),
                    "was_leader": i == leader, "taken_over_by": took})
        if i == leader and took is not None:
            leader = took
    return out


def _exit_reason(code: int) -> str:
    if code < 0:
        return f"killed by signal {-code}"
    known = {int(e): e.name.lower().replace("_", " ") for e in DroneExit}
    return f"exit code {code}" + (f" ({known[code]})" if code in known else "")


def _sim_time(s: Scenario, tick: int | None) -> float | None:
    return None if tick is None else tick * s.comm_every * s.dt_s


EXIT_GRACE_S = 30.0
"""How long the launcher waits for drone processes to exit once every drone has flown its
last tick, before it ends them (``_reap``: each a "killed" event)."""


def _watch(opts: LaunchOptions, s: Scenario, bus: Bus, run_id: str, rec: Recorder,
           procs: dict[int, subprocess.Popen], lost_at: dict[int, float],
           events: rundir.EventLog, control: RunControl | None = None,
           members: dict[int, tuple[int, ...]] | None = None) -> str:
    """Until every local drone has exited: report exits and stalls (a cockpit's pause is
    not one). ``procs`` by first drone, flying ``members`` (default: one each)."""
    members = members or {i: (i,) for i in procs}
    owner = {i: first for first, group in members.items() for i in group}
    reported: set[int] = set()
    progress, progress_at = -1, time.monotonic()
    ended_at: float | None = None  # when every drone had flown its last tick
    while True:
        for i, p in procs.items():
            code = p.poll()
            if code is not None and i not in reported:
                reported.add(i)
                if code != 0:
                    shard = f" (the shard of drones {list(members[i])})" if len(
                        members[i]) > 1 else ""
                    events.add("drone_exit", t=_sim_time(s, rec.last_tick.get(i)), drone_id=i,
                               detail=_exit_reason(code) + shard)
        # (no drone here, '--local ,': follow the remote ones, stalls included, until
        # each has sent its last state or is lost)
        if all(p.poll() is not None for p in procs.values()) and (procs or all(
                i in rec.finished or i in rec.crashed or i in lost_at for i in s.drone_ids)):
            return "completed" if all(p.returncode == 0 for p in procs.values()) else "faults"
        running = [i for first, p in procs.items() if p.poll() is None for i in members[first]]
        if running and all(i in rec.finished or i in rec.crashed for i in running) and all(
                i in rec.finished or i in rec.crashed or i in lost_at for i in s.drone_ids):
            # Every drone has flown its last tick: the processes still running are
            # exiting (25 of them on 2 cores can take seconds), not stalled; _reap ends
            # those that have not once EXIT_GRACE_S is over.
            ended_at = time.monotonic() if ended_at is None else ended_at
            if time.monotonic() - ended_at > EXIT_GRACE_S:
                return "completed" if all(p.returncode == 0 for p in procs.values()) else "faults"
            time.sleep(0.05)
            continue
        alive = [i for i in s.drone_ids if i not in lost_at]
        ticks = [rec.last_tick.get(i, -1) for i in alive]
        low = min(ticks, default=-1)
        # Progress is any drone's newer tick: a lock-step drone that stops holds every
        # other within a few ticks (they wait for it, or it paces them), so the swarm
        # stops as a whole. (The slowest drone's tick alone would call a stall when the
        # launcher hears a busy machine's monitor copies late, the flight going on.)
        heard = sum(rec.last_tick.values())
        if heard != progress or (control is not None and control.paused):
            progress, progress_at = heard, time.monotonic()
        elif not opts.realtime and time.monotonic() - progress_at > opts.stall_timeout_s:
            # The stalled drone is the one that went silent: the ones waiting on it keep
            # re-sending their states. If every drone is silent, the ones furthest behind;
            # if every drone has been declared lost, the processes still running.
            now = time.monotonic()
            behind = [i for i in alive if now - rec.last_wall.get(i, 0.0) > opts.stall_timeout_s]
            behind = (behind or [i for i in alive if rec.last_tick.get(i, -1) == low]
                      or [i for i, p in procs.items() if p.poll() is None])
            events.add("stall", t=_sim_time(s, low), drone_id=behind[0],
                       detail=f"drones {behind} made no progress past tick {low} for "
                              f"{opts.stall_timeout_s:g} s; ending the run")
            for i in behind:
                proc = procs.get(owner.get(i, -1))
                if proc is not None and proc.poll() is None:
                    proc.kill()  # a stopped process cannot hear "stop"
            return "stalled"
        time.sleep(0.05)


def _reap(procs: dict[int, subprocess.Popen], events: rundir.EventLog, s: Scenario,
          rec: Recorder) -> None:
    deadline = time.monotonic() + 5.0
    for p in procs.values():
        with contextlib.suppress(subprocess.TimeoutExpired):
            p.wait(timeout=max(deadline - time.monotonic(), 0.1))
    for i, p in procs.items():
        if p.poll() is None:
            events.add("killed", t=_sim_time(s, rec.last_tick.get(i)), drone_id=i,
                       detail="did not stop within 5 s")
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGKILL)
            p.wait()


def merge_steering(out: Path, ids: Iterable[int]) -> None:
    """The setpoints every drone applied (``drones/<id>/steering.jsonl``) as the run's
    ``steering.jsonl``, in tick order: what ``--steer`` replays. None applied: no file."""
    applied = [sp for i in ids if (f := out / "drones" / str(i) / "steering.jsonl").exists()
               for sp in setpoints.read(f)]
    (out / "steering.jsonl").unlink(missing_ok=True)
    if applied:
        setpoints.write(out / "steering.jsonl", applied)


def _assemble(s: Scenario, out: Path, controller: str,
              merge_events_of: Iterable[int]) -> RunResult:
    """The run's logs from every drone's ``.npy`` files (NaN rows where none exist); the
    events of the drones ``merge_events_of`` join the run's ``events.jsonl``."""
    rows, dt_log = s.steps // s.log_every, s.log_every * s.dt_s
    whole = Logs.empty(rows, len(s.drones), dt_log)
    sat = np.zeros(len(s.drones), dtype=np.int64)
    for i, d in enumerate(s.drones):
        folder = out / "drones" / str(d.id)
        if not (folder / "state.npy").exists():
            continue
        part = Logs.load(folder, dt_log)
        whole.put(i, part)
        done = folder / "done.json"
        sat[i] = (json.loads(done.read_text())["saturated_steps"] if done.exists()
                  else int((part.saturation[:, 0] != 0).sum() * s.log_every))
    events: list[dict] = []
    for d in s.drones:
        ev = out / "drones" / str(d.id) / "events.jsonl"
        if d.id not in merge_events_of:
            continue
        if ev.exists():
            events += [{**json.loads(x), "source": f"drone {d.id}"}
                       for x in ev.read_text().splitlines() if x.strip()]
    if events:  # the drones' own events join the launcher's, in wall-clock order
        log = rundir.EventLog(out / "events.jsonl")
        for event in sorted(events, key=lambda e: e.get("wall", 0.0)):
            log.add(**event)
        log.close()
    # The leader the drones flew with: the changes they recorded (the run's events, now
    # with theirs merged in).
    merged = rundir.read_events(out / "events.jsonl")
    lead = rundir.leader_column(s, whole.t, merged)
    return RunResult(s, controller, whole, sat, leader=lead, safety=_guarded(s, out),
                     losses=rundir.losses_of(s, merged))


def _guarded(s: Scenario, out: Path) -> dict | None:
    """What the safety filter did, from the drones' summaries (a drone without one
    counts nothing); None without a filter."""
    if s.formation.safety == "none":
        return None
    per: dict[str, dict] = {}
    for d in s.drones:
        done = out / "drones" / str(d.id) / "done.json"
        if done.exists():
            per.update(json.loads(done.read_text()).get("safety", {}))
    return guard_totals(per)


def gather(run_dir: Path, folders: Iterable[Path], plots: bool = True) -> list[int]:
    """Merge the logs of drones that flew elsewhere (their ``--out`` folders, copied
    here: each a ``drones/<id>/`` folder or a folder that holds one) into the run
    directory, and write its trajectory and metrics again. Returns the ids merged."""
    run = rundir.read_run(run_dir)
    s = rundir.flown_scenario(run_dir)
    merged = []
    for f in folders:
        f = Path(f)
        found = [f] if (f / "state.npy").exists() else sorted(
            p for p in (f / "drones").glob("*") if (p / "state.npy").exists())
        if not found:
            raise FileNotFoundError(f"{f}: no drone logs (no state.npy here or in drones/*/)")
        for d in found:
            if not d.name.isdigit() or int(d.name) not in s.drone_ids:
                raise ValueError(f"{d}: not a drone of {s.name} (ids {list(s.drone_ids)})")
            dest = run_dir / "drones" / d.name
            dest.mkdir(parents=True, exist_ok=True)
            for p in d.iterdir():
                if p.is_file():
                    shutil.copyfile(p, dest / p.name)
            merged.append(int(d.name))
    man = run.manifest
    result = _assemble(s, run_dir, man["controller"], merge_events_of=merged)
    base = rundir.manifest(s, "", "", [])  # what write_run writes anew; the rest is kept
    extra = {k: v for k, v in man.items() if k not in base}
    extra["remote_logs"] = {**man.get("remote_logs", {}),
                            **{str(i): "gathered" for i in merged}}
    extra["drones"] = _drone_summaries(run_dir, s.drone_ids)
    extra["refused_states"] = refused_states(extra["drones"])
    write_run(result, run_dir, plots=plots, engine=man.get("engine", "distributed"),
              events=[], **extra)
    return merged


def refused_states(drones: dict[str, object]) -> dict[str, object]:
    """What the drones' inboxes refused (:class:`swarm.link.lockstep.StateInbox`), from
    their summaries: ``conflicting`` (a second state of a sender and tick that said
    something else) and ``too_far_ahead`` (a tick past what any honest sender reaches),
    in all and by drone. No honest drone sends either: on a bus without access control
    they are what a rogue publisher leaves."""
    by: dict[str, dict[str, int]] = {}
    for i, d in drones.items():
        if isinstance(d, dict):
            got = {"conflicting": int(d.get("conflicting_states", 0)),
                   "too_far_ahead": int(d.get("states_too_far_ahead", 0))}
            if any(got.values()):
                by[i] = got
    return {"conflicting": sum(v["conflicting"] for v in by.values()),
            "too_far_ahead": sum(v["too_far_ahead"] for v in by.values()), "by_drone": by}


def _drone_summaries(out: Path, ids: tuple[int, ...]) -> dict[str, object]:
    res = {}
    for i in ids:
        done = out / "drones" / str(i) / "done.json"
        res[str(i)] = json.loads(done.read_text()) if done.exists() else "no summary (died)"
    return res
