"""Several drones in one OS process: a shard, with one bus session and one message a
tick for all of its drones.

Each drone of a shard is a :class:`agents.drone.Drone` as in a process of its own: its
plant, its controller, its references (told what that drone is told), its inbox, its
logs and events under ``drones/<id>/``. What they share is the process and its link:

- one thread flies them all, tick by tick: each publishes its tick-``k`` state, then
  the shard waits until every drone has the tick-``k`` states of its talkers (its shard
  mates' are there at once) with no listener elsewhere too far behind, then steps each;
- one message a tick leaves the shard: its drones' states, combined as the star's tick
  messages are, on ``shard_key(run, its drones' ids)``; every other shard hears it and
  keeps the states its drones read (no per-drone addressing: a launch has few shards);
- one Zenoh session holds every drone's liveliness token; a drone that crashes gives
  its token up at once, one that ends well keeps it until the shard ends.

So a lock-step run is the same for any split of the drones over shards: each drone
computes what it would in a process of its own, from the same states. A shard speaks
only to shards (``swarm launch --processes``, ``swarm agent --ids``); a launch's drones
are either all in shards or all one a process.
"""

from __future__ import annotations

import os
import queue
import sys
import time
from collections.abc import Sequence
from dataclasses import replace

from agents.drone import (
    EXIT_CRASHED,
    EXIT_ID_IN_USE,
    EXIT_NO_START,
    EXIT_OK,
    EXIT_STALLED,
    Drone,
    DroneOptions,
    serve_logs,
    wait_start,
)
from swarm.link.cockpit import GateBox
from swarm.link.lockstep import RESEND_S, wait_turn
from swarm.link.messages import (
    Bit,
    Command,
    ControlMessage,
    LinkReport,
    StateMessage,
    SteerMessage,
    encode_state,
)
from swarm.link.transport import (
    MONITOR_HZ,
    Bus,
    BusStats,
    Feed,
    IdInUseError,
    QueueFeed,
    logs_key,
)
from swarm.scenario import Scenario
from swarm.setpoints import Setpoint

__all__ = ["Shard", "fly_shard"]

_LAST = Bit.STOPPING | Bit.CRASHED


class _MateBus:
    """The bus a drone of a shard flies on: its states go to the shard (which hands
    them to its mates at once and sends them on in the tick's one message), its inbox
    is filled by the shard, and its monitor copies go out together (:meth:`Shard.monitor`)."""

    def __init__(self, shard: Shard, bus: Bus) -> None:
        self._shard, self._bus, self.run_id = shard, bus, bus.run_id

    @property
    def stats(self) -> BusStats:
        return self._bus.stats

    def state_feed(self, for_id: int | None = None) -> Feed:
        return QueueFeed()

    def publish_state(self, msg: StateMessage, to: object = None) -> None:
        self._shard.post(msg)

    def publish_monitor(self, msg: StateMessage) -> None:
        self._shard.monitor(msg)

    def publish_report(self, msg: LinkReport) -> None:
        self._bus.publish_report(msg)  # (each drone's own, a few a second: not combined)


class Shard:
    """The drones ``opts.shard_ids`` of ``scenario`` flown on one thread over ``bus``."""

    def __init__(self, opts: DroneOptions, scenario: Scenario, bus: Bus,
                 replayed: Sequence[Setpoint] = ()) -> None:
        self.opts, self.s, self.bus = opts, scenario, bus
        self.first = opts.shard_ids[0]
        mates = _MateBus(self, bus)
        self.drones = [Drone(replace(opts, drone_id=i, star=False), scenario, mates, replayed)  # type: ignore[arg-type]
                       for i in opts.shard_ids]
        self.active = list(self.drones)
        self.ids = frozenset(opts.shard_ids)
        self.codes: dict[int, int] = {}
        self._out: dict[int, list[bytes]] = {}  # tick -> its states not sent yet
        self._watched: dict[int, StateMessage] = {}  # drone -> its monitor copy not sent yet
        self._watched_due = 0.0  # monotonic time the next monitor message may go
        self._readers: dict[int, list[Drone]] = {}  # sender -> the drones here that read it
        self._wanted: set[int] = set()  # the senders of _readers
        self._wants()
        self.feed = bus.shard_feed(keep=self._keep)
        self.controls: queue.SimpleQueue[ControlMessage] = queue.SimpleQueue()
        self.gate = GateBox()  # a gated shard's (Command.START_GATED: a cockpit)

    # ------------------------------------------------------------------ messages
    def post(self, msg: StateMessage) -> None:
        """A drone's state (the loop's thread): to its mates that read it, now; to the
        other shards with the tick's message (:meth:`flush`)."""
        self._out.setdefault(msg.tick, []).append(encode_state(msg))
        for d in self.active if msg.flags & Bit.STOPPING else self._readers.get(
                msg.drone_id, ()):
            if d.opts.drone_id != msg.drone_id:
                d.inbox.put(msg)

    def monitor(self, msg: StateMessage) -> None:
        """A drone's monitor copy (at most ``MONITOR_HZ`` of each, and its last): out
        with the others' in one message at most ``MONITOR_HZ`` (a last one at once)."""
        self._watched[msg.drone_id] = msg
        if msg.flags & _LAST:
            self._watched_due = 0.0

    def flush(self) -> None:
        """Send what was posted: one message a tick (re-sends are of earlier ticks), and
        the monitor copies when due."""
        for tick in sorted(self._out):
            self.bus.publish_shard(self.opts.shard_ids, tick, self._out[tick])
        self._out.clear()
        now = time.monotonic()
        if self._watched and now >= self._watched_due:
            by_tick: dict[int, list[bytes]] = {}
            for m in self._watched.values():
                by_tick.setdefault(m.tick, []).append(encode_state(m))
            for tick, payloads in sorted(by_tick.items()):
                self.bus.publish_shard(self.opts.shard_ids, tick, payloads, monitor=True)
            self._watched.clear()
            self._watched_due = now + 1.0 / MONITOR_HZ

    def _wants(self) -> None:
        """Whose states the drones here read (:meth:`Drone.wants`: talkers and
        listeners), by sender: after every change of a graph."""
        readers: dict[int, list[Drone]] = {}
        for d in self.active:
            for i in d.talkers() | d.listeners():
                readers.setdefault(i, []).append(d)
        self._readers, self._wanted = readers, set(readers)

    def _keep(self, drone_id: int, flags: int) -> bool:
        """Which states of another shard's message to decode (the loop's thread)."""
        return drone_id not in self.ids and (drone_id in self._wanted
                                             or bool(flags & Bit.STOPPING))

    def receive(self, timeout_s: float) -> None:
        """Hand the states that came from other shards (waiting up to ``timeout_s``
        for the first) to the drones that read them."""
        got, _ = self.feed.get(timeout_s)
        for msg, _at in got:
            for d in self.active if msg.flags & Bit.STOPPING else self._readers.get(
                    msg.drone_id, ()):
                d.inbox.put(msg)

    # ------------------------------------------------------------------ the link's events
    def on_control(self, msg: ControlMessage) -> None:
        for d in self.drones:
            d.on_control(msg)
        if msg.command != Command.DROP:
            self.controls.put(msg)
        self.feed.wake()
        self.gate.moved.set()

    def on_alive(self, drone_id: int, alive: bool) -> None:
        for d in self.drones:
            d.on_alive(drone_id, alive)
        if not alive:
            self.feed.wake()
            self.gate.moved.set()

    def on_steer(self, msg: SteerMessage) -> None:
        for d in self.drones:
            d.on_steer(msg)

    def wait_gate(self, tick: int) -> tuple[bool, float]:
        """:meth:`Drone.wait_gate` for the shard: every drone takes the gate's new
        actions, and all wait until it lets tick ``tick`` fly; (False on stop or when
        the gate went silent, the seconds held). Held, each drone's last state goes to
        the monitor key once (the launcher sees where they stopped)."""
        told, held_since = False, None
        while True:
            self.gate.moved.clear()
            gate = self.gate.newest()
            if gate is not None:
                for d in self.active:
                    d.take_actions(gate.actions, tick)
            stop = self._handle()
            held = 0.0 if held_since is None else time.time() - held_since
            if stop:
                return False, held
            if gate is not None and gate.gate >= tick:
                return True, held
            if self.gate.silent_s() > self.opts.stall_timeout_s:
                for d in self.active:
                    d.events.add("stall", t=tick * self.s.comm_every * self.s.dt_s,
                                 drone_id=d.opts.drone_id,
                                 detail=f"at tick {tick}, no gate from the launcher for "
                                        f"{self.opts.stall_timeout_s:g} s")
                return False, held
            if held_since is None:
                held_since = time.time()
            if not told:
                for d in self.active:
                    if d.sent:
                        self.monitor(d.sent[-1])
                self._watched_due = 0.0
                self.flush()
                told = True
            self.gate.moved.wait(0.2)

    # ------------------------------------------------------------------ the loop
    def leave(self, d: Drone, code: int) -> None:
        """Drone ``d`` stops: its summary is written; a crashed drone's token goes once
        its last state is out (the launcher reports the loss then). A drone that ended
        well keeps its token until the shard ends, as a process's lasts until it exits:
        a token gone before its last state is heard would read as a loss (liveliness
        and states take different paths)."""
        self.flush()
        d.finish(code, flush=False)  # (the logs go to the disk at the end: run)
        self.active.remove(d)
        self.codes[d.opts.drone_id] = code
        if code == EXIT_CRASHED:
            self.bus.withdraw_alive(d.opts.drone_id)

    def _handle(self) -> bool:
        """Every drone's losses and controls; whether the run is to stop."""
        for d in self.active:
            d.handle_losses()
            d.handle_controls()
        self.flush()  # (a new graph's re-sends)
        self._wants()
        return any(d.stop for d in self.active)

    def gather_lockstep(self, tick: int, last: bool = False,
                        ) -> dict[int, dict[int, StateMessage]] | None:
        """:func:`wait_turn` for every drone of the shard, re-sending on a timer: by
        drone id its talkers' tick-``tick`` states (none if ``last``), or None on stop
        or stall."""
        started = last_send = time.monotonic()
        out: dict[int, dict[int, StateMessage]] = {}
        graphs: dict[int, object] = {}  # the graph each drone of out was served under
        while True:
            if self._handle():
                return None
            missing: set[int] = set()
            again = False
            for d in self.active:
                i = d.opts.drone_id
                if i in out and graphs[i] is d.refs.graph:
                    continue  # (served, and no loss since has changed whom it waits for)
                got = wait_turn(d.inbox, tick, d.talkers(), d.listeners(), 0.0, last)
                if d.drop_crashed(got.messages):
                    again = True  # (dropped from its graph at the next _handle)
                elif got.missing:
                    missing |= got.missing
                    out.pop(i, None)
                else:
                    out[i], graphs[i] = got.messages, d.refs.graph
            if again:
                continue
            if not missing:
                return {d.opts.drone_id: out[d.opts.drone_id] for d in self.active}
            now = time.monotonic()
            if now - last_send >= RESEND_S:
                for d in self.active:
                    d.resend()
                self.flush()
                for d in self.active:
                    d.stats["resends"] += 1
                last_send = now
            if now - started > self.opts.stall_timeout_s:
                for d in self.active:
                    d.events.add("stall", t=tick * self.s.comm_every * self.s.dt_s,
                                 drone_id=min(missing),
                                 detail=f"at tick {tick}, the shard still waits for "
                                        f"{sorted(missing)} after "
                                        f"{self.opts.stall_timeout_s:g} s")
                return None
            self.receive(max(RESEND_S - (now - last_send), 0.001))

    def gather_realtime(self, tick: int, wall0: float) -> dict[int, dict[int, StateMessage]]:
        """Until the tick is due, take the other shards' states as they come; then each
        drone's newest of its talkers (:meth:`Drone.gather_realtime`)."""
        due = wall0 + tick / self.s.comm_hz
        while (left := due - time.time()) > 0:
            self.receive(left)
        self.receive(0.0)
        return {d.opts.drone_id: d.gather_realtime(tick, wall0) for d in list(self.active)}

    def run(self) -> int:
        """Fly every drone of the shard to the end; the exit code (the first drone's
        that did not end well, else OK)."""
        s = self.s
        start = wait_start(self.controls, self.opts.start_timeout_s)
        if start is None:
            for d in self.drones:
                d.events.add("no_start", detail="stopped or timed out before start")
            return EXIT_NO_START
        wall0 = start.wall
        self.gate.started()
        for d in self.drones:
            d.events.add("start", t=0.0, drone_id=d.opts.drone_id,
                         detail=start.describe(self.opts.realtime))
            d._cpu0 = (os.times(), time.thread_time())
        tick, total = 0, s.steps
        while self.active:
            if start.gated:
                passed, held_s = self.wait_gate(tick)
                if not passed:
                    stopped = any(d.stop for d in self.active)
                    for d in list(self.active):
                        self.leave(d, EXIT_OK if stopped else EXIT_STALLED)
                    break
                wall0 += held_s  # (real time: a pause moves the shard's clock on)
            for d in list(self.active):
                if d.lose_scheduled():
                    self.leave(d, EXIT_OK)  # its [[loss]]: taken away (its logs end here)
            done_now = []
            for d in list(self.active):
                i = d.opts.drone_id
                d.refs.begin(d.set.step)
                crashed = d.set.crash_step[0] >= 0
                done = d.set.step >= total or crashed
                d.send(d.message(tick, d.period_flags | (Bit.STOPPING if done else 0)
                                 | (Bit.CRASHED if crashed else 0)))
                if crashed:
                    c = d.set.crashes()[0]
                    d.events.add("crashed", t=c["t"], drone_id=i,
                                 detail=f"left the flight envelope: {c['reason']}")
                    self.leave(d, EXIT_CRASHED)
                elif done:
                    done_now.append(d)
            self.flush()
            if done_now:  # (every drone has flown the same steps: all of them)
                ok = self.opts.realtime or self.gather_lockstep(tick, last=True) is not None
                for d in done_now:
                    self.leave(d, EXIT_OK if ok or d.stop else EXIT_STALLED)
                break
            if not self.active:
                break
            self._wants()
            t0 = time.perf_counter()
            msgs = (self.gather_realtime(tick, wall0) if self.opts.realtime
                    else self.gather_lockstep(tick))
            t1 = time.perf_counter()
            if msgs is None:
                stopped = any(d.stop for d in self.active)
                for d in list(self.active):
                    self.leave(d, EXIT_OK if stopped else EXIT_STALLED)
                break
            for d in self.active:
                d.advance(tick, msgs[d.opts.drone_id])
                d.report(tick)
            t2 = time.perf_counter()
            for d in self.active:  # (the shard's, in every drone's summary)
                d.stats["wait_s"] += t1 - t0
                d.stats["compute_s"] += t2 - t1
            tick += 1
        for d in self.drones:
            d.flush_logs()
        bad = [c for c in self.codes.values() if c != EXIT_OK]
        return bad[0] if bad else EXIT_OK


def fly_shard(opts: DroneOptions, scenario: Scenario, bus: Bus,
              replayed: Sequence[Setpoint] = ()) -> int:
    """The shard's life on ``bus``: listen, claim its drones' ids, wait for "start",
    fly, and serve its logs if asked; returns the exit code."""
    shard = Shard(opts, scenario, bus, replayed)
    bus.subscribe_control(shard.on_control)
    bus.subscribe_steer(shard.on_steer)
    bus.subscribe_gate(shard.gate.put)  # (only a launch that starts gated sends any)
    bus.watch_alive(shard.on_alive)
    try:
        for i in opts.shard_ids:
            bus.declare_alive(i, timeout_s=1.0 if opts.probe_s > 0 else 0.0)
    except IdInUseError as exc:
        print(f"shard {list(opts.shard_ids)}: {exc}", file=sys.stderr)
        return EXIT_ID_IN_USE
    code = shard.run()
    if opts.serve_logs_s > 0:
        serve_logs(bus, {logs_key(opts.run_id, d.opts.drone_id): d.folder
                         for d in shard.drones}, opts.serve_logs_s)
    return code
