"""One drone as one OS process: its own plant, its own flight controller, its own link.

Every communication tick ``k`` (``comm_hz``) the drone publishes its state, gathers the
tick-``k`` states its reference reads and steps its plant ``comm_every`` physics ticks:

- **lock-step** (default): it waits until the tick-``k`` state of every drone its
  reference reads (its talkers) is in, so the run equals the in-process engine's to
  round-off. It may run up to ``SLACK_TICKS`` ahead of the drones that read it (its
  listeners), which tell it how far they are: a pipeline rather than a barrier, so a
  drone seldom waits for states that are on their way (on a tree, such as a V, no
  drone waits for another to finish the same tick). It re-sends its recent states on
  a timer while it waits, since Zenoh keeps no history for late joiners;
- **real-time**: it paces ticks to the wall clock and uses the newest state it has of
  each talker, ignoring those older than the scenario's staleness bound.

The protocol's pieces (the inbox, whom a state goes to, the pacing constants) are plain
code in ``swarm.link.lockstep``; the drone runs them on any ``swarm.link.transport.Bus``: a Zenoh
session of its own (a process per drone) or an in-process bus shared with other drones
on threads (:func:`main`'s ``bus``), where tests fly the same protocol with no socket.

Several drones can share one process, each still a :class:`Drone`: ``agents.shard``
(``swarm launch --processes``, ``swarm agent --ids``).

Its logs are ``.npy`` files that the kernel writes in place, so a SIGKILL loses nothing
already logged. Run it through ``swarm agent``, ``swarm launch`` or
``python -m agents.drone`` (the same flags as ``swarm agent``).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import gc
import os
import queue
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numba
import numpy as np

from swarm import actions, setpoints
from swarm.analysis import rundir
from swarm.analysis.rundir import EventLog
from swarm.control import kinds
from swarm.engine import warmup
from swarm.engine.sim import DroneSet
from swarm.formation import consensus, steering
from swarm.formation.consensus import Coupling
from swarm.formation.references import References, as_told
from swarm.formation.steering import Steering, SteerStats, check
from swarm.link.agent_flags import DroneExit, add_agent_arguments
from swarm.link.cockpit import GateBox
from swarm.link.lockstep import (
    KEEP_SENT,
    RESEND_S,
    StateInbox,
    ahead_limit,
    recipients,
    wait_turn,
)
from swarm.link.messages import (
    MAX_REPORTED,
    Bit,
    Command,
    ControlMessage,
    Flags,
    LinkReport,
    StateMessage,
    SteerMessage,
    own_state,
    validate_run_id,
)
from swarm.link.transport import (
    MONITOR_HZ,
    REPORT_S,
    Bus,
    Endpoints,
    IdInUseError,
    endpoints_from_args,
    logs_key,
)
from swarm.ranges import parse_ids
from swarm.scenario import Scenario, load_scenario
from swarm.setpoints import Setpoint

MISSES_KEPT = 1000
"""A real-time drone keeps when and how late its first this many deadline misses were
(``done.json``'s ``deadline_missed``; ``deadline_misses`` counts them all)."""

EXIT_OK, EXIT_ID_IN_USE, EXIT_STALLED, EXIT_NO_START, EXIT_BAD_INPUT, EXIT_CRASHED = (
    DroneExit.OK, DroneExit.ID_IN_USE, DroneExit.STALLED, DroneExit.NO_START,
    DroneExit.BAD_INPUT, DroneExit.CRASHED)


@dataclass(frozen=True)
class DroneOptions:
    """What one drone process needs to know."""

    scenario: Path
    drone_id: int
    run_id: str
    out: Path  # the run directory; this drone writes under out/drones/<id>/
    endpoints: Endpoints = field(default_factory=Endpoints)
    realtime: bool = False
    coupling: Coupling = "consensus"
    kind: str | None = None  # inner loops; None = the scenario's
    stall_timeout_s: float = 10.0  # give up waiting for neighbours after this [s]
    star: bool = False  # take neighbours' states from the launcher's combined tick messages
    # Before claiming its id, listen this long for a running drone with the same id
    # (liveliness alone can miss one that joined moments ago). A launch's own drones,
    # started before the run, skip it.
    probe_s: float = 2.0
    start_timeout_s: float = 60.0  # give up waiting for "start" after this [s]
    # A drone on another machine than the launcher serves its logs this long after its
    # run (until the launcher says it has them), so the run directory is whole.
    serve_logs_s: float = 0.0  # [s]; 0: the launcher reads them from the disk
    steer: Path | None = None  # a steering.jsonl whose setpoints for this drone it replays
    events: Path | None = None  # an events.jsonl whose actions it flies (swarm.actions)
    # A shard: these drones in this one process (agents.shard), drone_id the first of
    # them; empty: drone_id alone, as a process of its own
    shard_ids: tuple[int, ...] = ()


class Drone:
    """The drone's run: state, inbox, references and the tick loop."""

    def __init__(self, opts: DroneOptions, scenario: Scenario, bus: Bus,
                 replayed: Sequence[Setpoint] = ()) -> None:
        self.opts, self.s, self.bus = opts, scenario, bus
        self.ids = scenario.drone_ids
        self.index = self.ids.index(opts.drone_id)
        self.folder = opts.out / "drones" / str(opts.drone_id)
        ctrl = scenario.controller if opts.kind is None else replace(scenario.controller,
                                                                     kind=opts.kind)
        self.set = DroneSet([scenario], [ctrl], rows=[(0, self.index)], log_folder=self.folder)
        # A follower is not told the leader's detours (nor flies them as a successor).
        # A steerable drone takes setpoints: replayed from a file, or live (on_steer).
        self.pilot = (Steering(scenario, [sp for sp in replayed if sp.drone_id == opts.drone_id])
                      if opts.drone_id in scenario.steerable_ids else None)
        self.refs = References(as_told(scenario, self.index), opts.coupling,
                               steering=self.pilot)
        self.setpoints: queue.SimpleQueue[SteerMessage] = queue.SimpleQueue()
        self.refusals = SteerStats()  # setpoints for drones that are not steerable
        self.steer_delay = Spread()  # real time: sent to taken [s]
        self._steer_logged = 0
        self._slots_logged = 0  # the slot assignments logged as events
        self._spells_logged = 0  # the safety filter's spells logged as events
        (self.folder / "steering.jsonl").unlink(missing_ok=True)
        self._talk: set[int] = set()  # whose states the reference reads
        self._listen: set[int] = set()  # who reads this drone's state
        self._graph: object = None  # the graph those were computed for
        self.lost: set[int] = set()
        self.everyone_else = tuple(i for i in self.ids if i != opts.drone_id)
        self.talkers()
        # Read on this thread, straight from the bus (no callback thread between); in a mesh
        # only the states addressed to this drone (its neighbours' and everyone's last).
        feed = (bus.tick_feed(keep=self.wants) if opts.star
                else bus.state_feed(for_id=opts.drone_id))
        self.inbox = StateInbox(feed=feed, ahead_limit=None if opts.realtime
                                else ahead_limit(len(self.ids)))
        self.controls: queue.SimpleQueue[ControlMessage] = queue.SimpleQueue()
        self.lost_q: queue.SimpleQueue[int] = queue.SimpleQueue()
        (self.folder / "events.jsonl").unlink(missing_ok=True)
        self.events = EventLog(self.folder / "events.jsonl")
        rundir.write_text(self.folder / "pid", str(os.getpid()))
        self.sent: list[StateMessage] = []
        self._used: dict[int, int] = {}  # the tick of each talker's state last flown on
        # Real time, in wall time: how long a state took from its sender to this drone's
        # inbox, and how old it was when this drone flew on it.
        self.delay, self.staleness = Spread(), Spread()
        self.missed: list[tuple[float, float]] = []  # (the tick's time, how late) [s]
        self.stats = {"deadline_misses": 0, "stale_neighbour_states": 0, "states_sent": 0,
                      "resends": 0, "wait_s": 0.0, "compute_s": 0.0, "id_conflicts": 0}
        self.flown_on: dict[int, int] = {}  # the tick of each talker's state last flown on
        self._exchanged: tuple[int, np.ndarray] = (-1, np.empty(9))  # (step, exchanged())
        self._outage: tuple[float, float | None] | None = None  # real time: (since, worst age)
        self._report_due = 0.0  # monotonic time the next link report goes out
        self.stop = False
        # A gated drone (Command.START_GATED): the gate it heard, and how many of its
        # actions it took
        self.gate = GateBox()
        self._actions_taken = 0
        self._monitor_due = 0.0  # monotonic time the next state goes to the monitor key
        self._cpu0: tuple[os.times_result, float] | None = None  # CPU clocks at "start"
        # Flags.SATURATED if a rotor limit bound in the last period, Flags.FILTERED if the
        # safety filter changed this drone's command then (its count of changes so far)
        self.period_flags, self._changed = 0, 0

    # ------------------------------------------------------------------ messages
    def message(self, tick: int, flags: int = 0) -> StateMessage:
        lg, row = self.set.views, max(self.set.step - 1, 0) // self.s.log_every
        if self.refs.graph.leader == self.index:
            flags |= Bit.LEADER
        return own_state(self.opts.run_id, self.opts.drone_id, tick, self.set.step * self.s.dt_s,
                         self.set.x[0], lg.disturbance_estimate[row, 0], lg.reference[row, 0],
                         lg.rotor_speed[row, 0], self.exchanged()[6:9], flags,
                         time.time(), self.refs.frame_heading(self.index, self.set.step))

    def exchanged(self) -> np.ndarray:
        """``(9,)`` what this drone tells its neighbours now (its row of
        :meth:`DroneSet.exchanged`), worked out once a step (its message and its
        references both read it)."""
        if self._exchanged[0] != self.set.step:
            self._exchanged = (self.set.step, self.set.exchanged()[0])
        return self._exchanged[1]

    def send(self, msg: StateMessage) -> None:
        self.publish(msg)
        self.sent = [*self.sent[1 - KEEP_SENT:], msg]
        self.stats["states_sent"] += 1

    def resend(self) -> None:
        """Every state of :attr:`sent` again, to every neighbour: one a listener lacks
        may have been lost (a late joiner) or addressed elsewhere (the graph changed)."""
        for m in self.sent:
            self.publish(replace(m, flags=m.flags | Flags.RESEND))
        self.stats["states_sent"] += len(self.sent)

    def report(self, tick: int, now: bool = False) -> None:
        """The drone's link report (:class:`LinkReport`), every ``REPORT_S`` (``now``:
        at once, as at its end): what it sent, and what it took and flew on of whom."""
        wall = time.monotonic()
        if not now and wall < self._report_due:
            return
        self._report_due = wall + REPORT_S
        taken = self.inbox.taken
        heard = tuple((i, taken.get(i, 0), self.flown_on.get(i, -1))
                      for i in sorted(taken.keys() | self.flown_on.keys())[:MAX_REPORTED])
        self.bus.publish_report(LinkReport(
            self.opts.run_id, self.opts.drone_id, tick, int(self.stats["states_sent"]),
            int(self.stats["resends"]), heard))

    def publish(self, msg: StateMessage) -> None:
        """To :func:`recipients` (in real time to talkers and listeners every tick: the
        live view shows the states, and the wall clock sets their rate); the last state
        to every drone (see :meth:`finished`). To the monitor key at most
        ``MONITOR_HZ``, and always the last state (the launcher tells a normal end from
        a loss by it). In a star the launcher's coordinator gets every state: no
        addressing, no monitor copies."""
        if self.opts.star:
            self.bus.publish_state(msg)
            return
        last = msg.flags & Bit.STOPPING
        to = (self.everyone_else if last else
              recipients(msg.tick, msg.flags, self.talkers(), self.listeners(),
                         paced=not self.opts.realtime))
        self.bus.publish_state(msg, to=to)
        now = time.monotonic()
        if now >= self._monitor_due or last:
            self.bus.publish_monitor(msg)
            self._monitor_due = now + 1.0 / MONITOR_HZ

    def wants(self, drone_id: int, flags: int) -> bool:
        """Which states of a star's tick message to decode (on the loop's thread): the
        neighbours', and any drone's last (see :meth:`finished`)."""
        return drone_id != self.opts.drone_id and (drone_id in self._talk
                                                   or drone_id in self._listen
                                                   or bool(flags & Bit.STOPPING))

    def on_own_id(self, msg: StateMessage) -> None:
        """A state with our id (transport thread): our own never come back (the bus
        publishes to remote sessions only), so another process claims the id."""
        self.stats["id_conflicts"] += 1
        if self.stats["id_conflicts"] == 1:
            self.events.add("id_conflict", t=msg.t, drone_id=msg.drone_id,
                            detail="another process publishes states with this id")

    def finished(self, drone_id: int) -> bool:
        """Whether ``drone_id`` sent its last state (a normal end, not a loss): its
        buffered states stay usable."""
        got = self.inbox.latest(drone_id)
        return got is not None and got.msg.flags & (Flags.STOPPING | Flags.CRASHED) == (
            Flags.STOPPING)

    def drop_crashed(self, messages: dict[int, StateMessage]) -> bool:
        """Queue the loss of every sender of a ``CRASHED`` state among ``messages`` (its
        state is not one to follow); whether there was one."""
        crashed = [i for i, m in messages.items() if m.flags & Flags.CRASHED]
        for i in crashed:
            self.lost_q.put(i)
        return bool(crashed)

    def on_alive(self, drone_id: int, alive: bool) -> None:
        if not alive and drone_id != self.opts.drone_id:
            self.lost_q.put(drone_id)
            self.inbox.wake()

    def on_steer(self, msg: SteerMessage) -> None:
        """A setpoint (transport thread): this drone's own are queued for the next tick;
        the scenario's leader counts those for drones nobody may steer."""
        if msg.drone_id == self.opts.drone_id and self.pilot is not None:
            self.setpoints.put(msg)
        elif (self.index == self.s.leader_index
              and msg.drone_id not in self.s.steerable_ids):
            check(self.s, msg.drone_id, msg.kind, msg.value, self.refusals)

    def take_setpoints(self, tick: int) -> None:
        """The setpoints that came since the last tick take effect at ``tick`` (the last
        one counts; :meth:`log_setpoints` logs it once applied); in real time, how long
        each took from its sender is recorded."""
        if self.pilot is None:
            return
        while not self.setpoints.empty():
            msg = self.setpoints.get()
            self.pilot.take(tick, msg.drone_id, msg.kind, msg.value)
            if self.opts.realtime and msg.wall_s > 0:
                self.steer_delay.add(time.time() - msg.wall_s)

    def log_setpoints(self) -> None:
        """Append the setpoints applied since the last call to ``steering.jsonl``."""
        if self.pilot is None:
            return
        new = self.pilot.applied[self._steer_logged:]
        if new:
            with (self.folder / "steering.jsonl").open("a") as f:
                for sp in new:
                    f.write(rundir.dumps(sp.as_json(wall=time.time()), indent=None) + "\n")
            self._steer_logged += len(new)

    def on_control(self, msg: ControlMessage) -> None:
        self.controls.put(msg)
        self.inbox.wake()
        self.gate.moved.set()

    def wait_gate(self, tick: int) -> tuple[bool, float]:
        """Take the gate's new actions, and wait until it lets tick ``tick`` fly
        (keeping up with losses and controls meanwhile); returns (False on stop, the
        seconds it was held). A drone held at the gate is paused, not stalled: its
        neighbours are held at it too (and in real time the time it was held is not
        counted against its deadlines). The launcher sends the gate every
        ``swarm.link.cockpit.HEARTBEAT_S`` even unchanged: none for the stall timeout
        means it is gone, and the drone stops (a stall), rather than wait for ever."""
        told, held_since = False, None
        while True:
            self.gate.moved.clear()
            gate = self.gate.newest()
            if gate is not None:
                self.take_actions(gate.actions, tick)
            self.handle_losses()
            self.handle_controls()
            held = 0.0 if held_since is None else time.time() - held_since
            if self.stop:
                return False, held
            if gate is not None and gate.gate >= tick:
                return True, held
            if self.gate.silent_s() > self.opts.stall_timeout_s:
                self.events.add("stall", t=tick * self.s.comm_every * self.s.dt_s,
                                drone_id=self.opts.drone_id,
                                detail=f"at tick {tick}, no gate from the launcher for "
                                       f"{self.opts.stall_timeout_s:g} s")
                return False, held
            if held_since is None:
                held_since = time.time()
            if not told and self.sent and not self.opts.star:
                self.bus.publish_monitor(self.sent[-1])  # (the launcher: where it stopped)
                told = True
            self.gate.moved.wait(0.2)

    def take_actions(self, told: Sequence[dict], tick: int) -> None:
        """Fly the actions of ``told`` not taken yet (:mod:`swarm.actions`) from their
        ticks: the scenario, the references and the wind are amended. The launcher
        sends each for a tick past its gate, so none comes too late; one that did would
        be logged and not flown (the run could no longer equal its replay)."""
        new = []
        for obj in told[self._actions_taken:]:
            try:
                a = actions.from_json(obj, self.s, "gate")
            except ValueError as exc:
                self.events.add("action_refused", t=tick * self.s.comm_every * self.s.dt_s,
                                drone_id=self.opts.drone_id, detail=str(exc))
                continue
            if a.tick < tick:
                self.events.add("action_late", t=tick * self.s.comm_every * self.s.dt_s,
                                drone_id=self.opts.drone_id,
                                detail=f"{a.describe()} for tick {a.tick}, at tick {tick}")
                continue
            new.append(a)
        self._actions_taken = len(told)
        if not new:
            return
        try:
            self.s = actions.amend(self.s, new)
        except ValueError as exc:
            self.events.add("action_refused", t=tick * self.s.comm_every * self.s.dt_s,
                            drone_id=self.opts.drone_id, detail=str(exc))
            return
        self.refs.amend(as_told(self.s, self.index))
        self.set.amend_wind([self.s])

    # ------------------------------------------------------------------ events
    def handle_losses(self) -> None:
        graph = self.refs.graph
        self._handle_losses()
        if self.refs.graph is not graph and not self.opts.realtime:
            self.resend()  # a new listener (a leader's successor's) may lack them

    def _handle_losses(self) -> None:
        while not self.lost_q.empty():
            lost = self.lost_q.get()
            if lost in self.lost or lost not in self.ids or self.finished(lost):
                continue  # (a neighbour that finished left its last states in the inbox)
            self.lost.add(lost)
            t = self.set.step * self.s.dt_s
            was_leader = self.ids.index(lost) == self.refs.graph.leader
            new = self.refs.lose(self.ids.index(lost))
            self.events.add("drone_lost", t=t, drone_id=lost,
                            detail=f"seen by drone {self.opts.drone_id} through liveliness")
            if was_leader:
                if new is not None:
                    self.events.add("leader_change", t=t, drone_id=self.ids[new],
                                    detail=f"drone {self.ids[new]} takes over from {lost}",
                                    replaces=lost)
                else:
                    self.events.add("hold", t=t, drone_id=lost,
                                    detail="leader lost: every drone holds position")

    def lose_scheduled(self) -> bool:
        """The scenario's ``[[loss]]`` due at this tick, as the in-process engine takes
        them: the others leave the graph now; if this drone is lost, its last state goes
        out (a normal end, not a fault) and it stops. Whether it stopped."""
        for j in self.refs.due_losses(self.set.step):
            t = self.set.step * self.s.dt_s
            if j == self.index:
                self.events.add("drone_lost", t=t, drone_id=self.opts.drone_id,
                                detail="[[loss]] in the scenario: this drone stops")
                self.send(self.message(self.set.step // self.s.comm_every, Flags.STOPPING))
                return True
            self.lost.add(self.ids[j])
            self.refs.lose(j, self.set.step)
            for ev in self.refs.losses[-1].events(self.s, "[[loss]] in the scenario"):
                self.events.add(**ev)
        return False

    def handle_controls(self) -> None:
        while not self.controls.empty():
            c = self.controls.get()
            if c.command == Command.STOP:
                self.stop = True
            elif c.command == Command.DROP and c.drone_id >= 0:
                self.lost_q.put(c.drone_id)

    def wait_start(self) -> Start | None:
        """Block until "start" (:func:`wait_start`); None on stop or timeout."""
        return wait_start(self.controls, self.opts.start_timeout_s)

    # ------------------------------------------------------------------ the loop
    def _roles(self) -> None:
        g = self.refs.graph
        if self._graph is not g:  # the graph changes when a drone is lost, or at a change
            self._talk = {self.ids[j] for j in consensus.talkers(g, self.index)}
            self._listen = {self.ids[j] for j in consensus.listeners(g, self.index)}
            if self.refs.barrier is not None:  # the safety filter hears whoever is near:
                self._talk = self._listen = set(self.everyone_else)  # so, everyone
            self._graph = g

    def talkers(self) -> set[int]:
        """Ids whose tick-k states this drone's reference reads: it waits for them."""
        self._roles()
        return self._talk - self.lost

    def listeners(self) -> set[int]:
        """Ids whose references read this drone's state: it runs at most
        ``SLACK_TICKS`` ahead of them, so a leader cannot run away."""
        self._roles()
        return self._listen - self.lost

    def gather_lockstep(self, tick: int, last: bool = False) -> dict[int, StateMessage] | None:
        """:func:`wait_turn`, re-sending on a timer: the talkers' tick-``tick`` states
        (none if ``last``), or None on stop or stall."""
        started = last_send = time.monotonic()
        while True:
            self.handle_losses()
            self.handle_controls()
            if self.stop:
                return None
            got = wait_turn(self.inbox, tick, self.talkers(), self.listeners(), RESEND_S,
                            last)
            if self.drop_crashed(got.messages):
                continue  # dropped from the graph, then wait for the others
            if not got.missing:
                return got.messages
            now = time.monotonic()
            if now - last_send >= RESEND_S:
                self.resend()
                self.stats["resends"] += 1
                last_send = now
            if now - started > self.opts.stall_timeout_s:
                self.events.add("stall", t=tick * self.s.comm_every * self.s.dt_s,
                                drone_id=min(got.missing),
                                detail=f"at tick {tick}, still waiting for "
                                       f"{sorted(got.missing)} after "
                                       f"{self.opts.stall_timeout_s:g} s")
                return None

    def gather_realtime(self, tick: int, wall0: float) -> dict[int, StateMessage]:
        self.inbox.discard_before(tick)  # (real time reads the newest: keep no older tick)
        period = 1.0 / self.s.comm_hz
        due = wall0 + tick * period
        now = time.time()
        if now > due + period:
            self.stats["deadline_misses"] += 1
            if len(self.missed) < MISSES_KEPT:  # (when: to tell a stall's cause)
                self.missed.append((round(tick * period, 3), round(now - due, 4)))
        elif now < due:  # file the states as they come: their arrival times are true
            self.inbox.poll(due - now)
        self.handle_losses()
        self.handle_controls()
        out = {}
        t_now = tick * self.s.comm_every * self.s.dt_s
        talkers, newest = sorted(self.talkers()), None
        for i in talkers:
            got = self.inbox.latest(i)
            if got is None:
                continue
            newest = got.msg.t if newest is None else max(newest, got.msg.t)
            if self.drop_crashed({i: got.msg}):
                continue
            if got.msg.wall_s > 0 and got.msg.tick != self._used.get(i):  # once a state
                wall_now = time.time()
                arrived = wall_now - (time.monotonic() - got.received_at)
                self.delay.add(arrived - got.msg.wall_s)
                self.staleness.add(wall_now - got.msg.wall_s)
                self._used[i] = got.msg.tick
            if t_now - got.msg.t <= self.s.formation.staleness_s:
                out[i] = got.msg
            else:
                self.stats["stale_neighbour_states"] += 1
        # (a drone that has heard nobody yet is not cut off before the staleness bound)
        cut = bool(talkers) and not out and (newest is not None
                                             or t_now >= self.s.formation.staleness_s)
        self._follow_outage(t_now, cut, None if newest is None else t_now - newest)
        return out

    def _follow_outage(self, t_now: float, cut: bool, age: float | None) -> None:
        """Real time: a spell in which the drone has talkers but flies on none of their
        states (``cut``: each older than ``formation.staleness_s``, or none heard) is
        logged once it ends, or at the drone's end, as an ``outage`` event: from
        ``t`` to ``t_end`` (simulated [s]), ``age_max_s`` the newest state's age at its
        worst (``age``: now, None if it has none). The manifest's ``outages``."""
        if cut:
            if self._outage is None:
                self._outage = (t_now, age)
            elif age is not None:
                self._outage = (self._outage[0], max(self._outage[1] or 0.0, age))
            return
        if self._outage is not None:
            t0, worst = self._outage
            self._outage = None
            self.events.add("outage", t=t0, drone_id=self.opts.drone_id, t_end=t_now,
                            age_max_s=worst,
                            detail=f"flew on no talker's state for {t_now - t0:.2f} s"
                                   + ("" if worst is None else
                                      f" (the newest {worst:.2f} s old at worst)"))

    def run(self) -> int:
        s = self.s
        start = self.wait_start()
        if start is None:
            self.events.add("no_start", detail="stopped or timed out before start")
            return EXIT_NO_START
        wall0 = start.wall
        self.gate.started()
        self.events.add("start", t=0.0, drone_id=self.opts.drone_id,
                        detail=start.describe(self.opts.realtime))
        self._cpu0 = (os.times(), time.thread_time())
        tick, total, code = 0, s.steps, EXIT_OK
        while True:
            if start.gated:
                passed, held_s = self.wait_gate(tick)
                if not passed:
                    code = EXIT_OK if self.stop else EXIT_STALLED
                    break
                wall0 += held_s  # (real time: a pause moves the drone's clock on)
            if self.lose_scheduled():
                break  # this drone's [[loss]]: taken away (its logs end here)
            self.refs.begin(self.set.step)  # (a shape change's graph: whom to wait for)
            crashed = self.set.crash_step[0] >= 0
            done = self.set.step >= total or crashed
            flags = self.period_flags | (Bit.STOPPING if done else 0) | (
                Bit.CRASHED if crashed else 0)
            self.send(self.message(tick, flags))
            if crashed:  # its neighbours drop it: nobody waits for its last state
                c = self.set.crashes()[0]
                self.events.add("crashed", t=c["t"], drone_id=self.opts.drone_id,
                                detail=f"left the flight envelope: {c['reason']}")
                code = EXIT_CRASHED
                break
            if done:
                if not self.opts.realtime and self.gather_lockstep(tick, last=True) is None:
                    code = EXIT_OK if self.stop else EXIT_STALLED
                break
            t0 = time.perf_counter()
            msgs = (self.gather_realtime(tick, wall0) if self.opts.realtime
                    else self.gather_lockstep(tick))
            t1 = time.perf_counter()
            self.stats["wait_s"] += t1 - t0
            if msgs is None:
                code = EXIT_OK if self.stop else EXIT_STALLED
                break
            self.advance(tick, msgs)
            self.stats["compute_s"] += time.perf_counter() - t1
            self.report(tick)
            tick += 1
        self.finish(code)
        return code

    def advance(self, tick: int, msgs: dict[int, StateMessage]) -> None:
        """The references of tick ``tick`` from the talkers' states ``msgs`` (by id), and
        the plant stepped over the tick (events and setpoints logged on the way)."""
        s = self.s
        kin = np.full((len(self.ids), 9), np.nan)  # as DroneSet.exchanged() rows
        kin[self.index] = self.exchanged()
        headings = np.zeros((len(self.ids), 2))  # (References.frame_heading's)
        for i, m in msgs.items():
            j = self.ids.index(i)
            kin[j, 0:6], kin[j, 6:9], headings[j] = m.state[0:6], m.acceleration, m.heading
            self.flown_on[i] = m.tick
        heard = np.isfinite(kin[:, 0])
        n = min(s.comm_every, s.steps - self.set.step)
        self.take_setpoints(tick)
        traj, mode, base = self.refs.row(self.index, self.set.step, n, kin, heard, headings)
        if len(self.refs.shapes.assigned) > self._slots_logged:  # (a change, a loss)
            for ev in self.refs.slot_events(self._slots_logged):
                self.events.add(**ev)
            self._slots_logged = len(self.refs.shapes.assigned)
        if len(self.refs.guarded.spells) > self._spells_logged:
            for ev in self.refs.guarded.spell_events(self.ids, self._spells_logged):
                self.events.add(**ev)
            self._spells_logged = len(self.refs.guarded.spells)
        self.log_setpoints()
        sat0 = self.set.sat_steps[0]
        self.set.advance(traj[None], mode, base)
        changed = int(self.refs.guarded.changed[self.index])
        self.period_flags = ((Bit.SATURATED if self.set.sat_steps[0] > sat0 else 0)
                             | (Bit.FILTERED if changed > self._changed else 0))
        self._changed = changed

    def cpu_since_start(self) -> dict[str, float]:
        """CPU time of this process since "start" [s]: all threads (user, system), and
        the tick loop's own thread."""
        if self._cpu0 is None:
            return {}
        (t0, loop0), t1 = self._cpu0, os.times()
        return {"cpu_user_s": t1.user - t0.user, "cpu_system_s": t1.system - t0.system,
                "cpu_loop_s": time.thread_time() - loop0}

    def flush_logs(self) -> None:
        """Write the logs' memory maps through to the disk (they are in the page cache,
        which every process reads, already: a SIGKILL loses none of it)."""
        for arr in vars(self.set.logs).values():
            if isinstance(arr, np.memmap):
                arr.flush()

    def finish(self, code: int, flush: bool = True) -> None:
        """Write ``done.json`` and the "stop" event (``flush``: the logs through to the
        disk first; a shard does it once all its drones have stopped)."""
        if flush:
            self.flush_logs()
        self.report(self.set.step // self.s.comm_every, now=True)
        self._follow_outage(self.set.step * self.s.dt_s, False, None)  # (one to its end)
        summary = {"exit_code": code, "ticks": self.set.step // self.s.comm_every,
                   "steps": self.set.step, "saturated_steps": int(self.set.sat_steps[0]),
                   "bus": dataclasses.asdict(self.bus.stats),
                   "dropped_stale": self.inbox.dropped_stale,
                   "conflicting_states": self.inbox.conflicting,
                   "states_too_far_ahead": self.inbox.too_far_ahead,
                   "states_taken": {str(i): n for i, n in sorted(self.inbox.taken.items())},
                   "crashes": self.set.crashes(),
                   "message_delay_s": self.delay.summary(),
                   "staleness_s": self.staleness.summary(), **self.stats,
                   "deadline_missed": [list(m) for m in self.missed],
                   "steering": {**(self.pilot.stats.as_dict() if self.pilot else {}),
                                **{k: v for k, v in self.refusals.as_dict().items() if v},
                                "delay_s": self.steer_delay.summary()},
                   **({} if self.refs.barrier is None else
                      {"safety": self.refs.guarded.as_dict(self.ids, [self.index])["drones"]}),
                   **self.cpu_since_start()}
        rundir.write_json(self.folder / "done.json", summary)
        self.events.add("stop", t=self.set.step * self.s.dt_s, drone_id=self.opts.drone_id,
                        detail=f"exit {code}")
        self.events.close()


@dataclass(frozen=True)
class Start:
    """The launch's start, as a drone heard it."""

    wall: float  # the wall-clock start time (Unix) [s]
    gated: bool  # fly no tick past the launcher's gate (a cockpit: Command.START_GATED)

    def describe(self, realtime: bool) -> str:
        """The "start" event's detail."""
        return ("real-time" if realtime else "lock-step") + (", gated" if self.gated else "")


def wait_start(controls: queue.SimpleQueue[ControlMessage], timeout_s: float) -> Start | None:
    """Take control messages until "start" (its wall-clock start time, or now if it
    names none); None on "stop" or after ``timeout_s`` [s]."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            c = controls.get(timeout=0.1)
        except queue.Empty:
            continue
        if c.command in (Command.START, Command.START_GATED):
            return Start(c.value if c.value > 0 else time.time(),
                         c.command == Command.START_GATED)
        if c.command == Command.STOP:
            return None
    return None


class Spread:
    """A running sample of durations [s]: the median, 99th percentile and max of the last
    ``keep`` (and the max and count of all). Its ring is allocated and written through
    at once, so a long run's memory does not grow while it fills (a soak's slope)."""

    def __init__(self, keep: int = 20000) -> None:
        self._buf = np.full(keep, np.nan)
        self._keep, self._next, self.count, self.max = keep, 0, 0, 0.0

    def add(self, x: float) -> None:
        self.count += 1
        self.max = max(self.max, x)
        self._buf[self._next] = x  # (a ring: the newest replace the oldest)
        self._next = (self._next + 1) % self._keep

    def summary(self) -> dict[str, float | int | None]:
        if not self.count:
            return {"median": None, "p99": None, "max": None, "count": 0}
        a = self._buf[:min(self.count, self._keep)]
        return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)),
                "max": self.max, "count": self.count}


def batch_scheduling() -> None:
    """Schedule this process as a batch job (Linux ``SCHED_BATCH``; elsewhere nothing):
    every thread it has, and those Zenoh starts later, which inherit it.

    A lock-step drone is a throughput job. Under the default policy a drone whose state
    wakes a neighbour is often preempted by it in the middle of its ``put`` (which then
    took 120-260 us of wall time for 12-50 us of CPU, 3 drones on 2 cores); a batch
    task's wake-ups preempt nobody. Measured with 3 drones: 1 431-1 692 ticks/s against
    1 213-1 290, three alternating pairs; with 6 and 12 no clear difference either way.
    Real-time drones keep the default: their wake-ups are deadlines."""
    policy = getattr(os, "SCHED_BATCH", None)
    if policy is None:
        return
    tasks = Path("/proc/self/task")
    for tid in [int(t.name) for t in tasks.iterdir()] if tasks.is_dir() else [0]:
        with contextlib.suppress(OSError):  # (a thread that just ended)
            os.sched_setscheduler(tid, policy, os.sched_param(0))


def main(opts: DroneOptions, bus: Bus | None = None) -> int:
    """Run one drone; returns the process exit code.

    Args:
        opts: what the drone flies and where.
        bus: fly on this bus (an ``InProcessBus``: several drones in one process, for
            tests); it stays open. None: a ``ZenohBus`` on ``opts.endpoints``, for this
            process alone.
    """
    try:
        scenario = load_scenario(opts.scenario)
    except ValueError as exc:
        print(f"drone {opts.drone_id}: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    unknown = [i for i in opts.shard_ids or (opts.drone_id,) if i not in scenario.drone_ids]
    if unknown:
        print(f"drone {unknown[0]}: {opts.scenario}: no [[drone]] with id {unknown[0]} "
              f"(ids: {list(scenario.drone_ids)})", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        replayed = (steering.recorded(scenario) if opts.steer is None
                    else setpoints.read(opts.steer, scenario.steerable_ids))
        if opts.events is not None:
            scenario = actions.amend(scenario, actions.read(opts.events, scenario))
    except ValueError as exc:
        print(f"drone {opts.drone_id}: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if bus is None:  # (the whole process: when the drone has it alone)
        if not opts.realtime:
            batch_scheduling()  # (before numba starts its threads, which inherit it)
        # Its sets are a row each: one thread, so no advance switches numba's count
        # (swarm.engine.sim.on_threads) and back, 20 us a call.
        numba.set_num_threads(1)
    # Load every kernel it may fly, as leader or follower, before it says "alive": what
    # compiled after the start would stall the drones that wait on it.
    warmup.ensure(["drone"], scenario, opts.coupling, opts.kind, out=sys.stdout)
    if opts.shard_ids:
        from agents.shard import fly_shard as fly_it  # (it builds on this module)
    else:
        fly_it = fly
    if bus is not None:
        return fly_it(opts, scenario, bus, replayed)
    from swarm.link.transport import ZenohBus  # (zenoh loads only for a drone on the network)

    with ZenohBus(opts.run_id, opts.endpoints) as zenoh_bus:
        # What is loaded by now (numba's compiled kernels, Zenoh, the scenario) lives as
        # long as the process: out of the collector's sight, a full collection takes
        # microseconds instead of some 30 ms (one real-time deadline and more).
        gc.freeze()
        return fly_it(opts, scenario, zenoh_bus, replayed)


def fly(opts: DroneOptions, scenario: Scenario, bus: Bus,
        replayed: Sequence[Setpoint] = ()) -> int:
    """The drone's life on ``bus``: listen, claim its id, wait for "start", fly, and
    serve its logs if asked; returns the exit code."""
    drone = Drone(opts, scenario, bus, replayed)
    bus.subscribe_states(drone.on_own_id, sender=opts.drone_id)
    bus.subscribe_control(drone.on_control)
    bus.subscribe_gate(drone.gate.put)  # (only a launch that starts gated sends any)
    if drone.pilot is not None or drone.index == scenario.leader_index:
        bus.subscribe_steer(drone.on_steer)
    bus.watch_alive(drone.on_alive)
    end = time.monotonic() + opts.probe_s
    while time.monotonic() < end and not drone.stats["id_conflicts"]:
        time.sleep(0.02)
    try:
        if drone.stats["id_conflicts"]:
            raise IdInUseError(f"drone {opts.drone_id} is already alive in run "
                               f"{opts.run_id!r} (its states are on the bus)")
        # (a launch's own drones, probe_s = 0, were handed their ids: no wait for others')
        bus.declare_alive(opts.drone_id, timeout_s=1.0 if opts.probe_s > 0 else 0.0)
    except IdInUseError as exc:
        print(f"drone {opts.drone_id}: {exc}", file=sys.stderr)
        return EXIT_ID_IN_USE
    code = drone.run()
    if opts.serve_logs_s > 0:
        serve_logs(bus, {logs_key(opts.run_id, opts.drone_id): drone.folder},
                   opts.serve_logs_s)
    return code


def serve_logs(bus: Bus, folders: dict[str, Path], timeout_s: float) -> bool:
    """Serve the files of each folder on its key (:meth:`Bus.serve_files`; a shard
    serves each of its drones' on that drone's) until the launcher says it has them
    all, or ``timeout_s`` [s]; whether it did."""
    left = {}
    for key, folder in folders.items():
        files = {p.name: p.read_bytes() for p in sorted(folder.iterdir())
                 if p.is_file() and not p.name.startswith(".")}
        left[key] = threading.Event()
        bus.serve_files(key, files, left[key].set)
        print(f"drone: serving its logs on {key} for up to {timeout_s:g} s", flush=True)
    end = time.monotonic() + timeout_s
    ok = all(e.wait(max(end - time.monotonic(), 0.0)) for e in left.values())
    if not ok:
        print(f"drone: nobody fetched some logs; they stay in "
              f"{', '.join(str(f) for f in folders.values())} (merge them with "
              f"'swarm gather RUN_DIR FOLDER')", file=sys.stderr)
    return ok


def options_from_args(ns: argparse.Namespace) -> DroneOptions:
    """The :class:`DroneOptions` of the flags of :func:`swarm.link.agent_flags.add_agent_arguments`
    (``swarm agent`` and ``python -m agents.drone``).

    Raises:
        ValueError: a bad run id (the message names ``--run-id``).
    """
    try:
        validate_run_id(ns.run_id)
    except ValueError as exc:
        raise ValueError(f"--run-id: {exc} (the launch prints its run id)") from None
    try:
        shard = () if ns.ids is None else parse_ids(ns.ids)
    except ValueError as exc:
        raise ValueError(f"--ids: {exc}") from None
    kinds.load_modules(ns.controller_module)  # (the kinds it registers: before the scenario)
    return DroneOptions(
        scenario=Path(ns.scenario), drone_id=shard[0] if shard else ns.id,
        shard_ids=shard, run_id=ns.run_id, out=Path(ns.out),
        endpoints=endpoints_from_args(ns), realtime=ns.realtime, coupling=ns.coupling,
        kind=ns.controller, stall_timeout_s=ns.stall_timeout, star=ns.star,
        probe_s=ns.probe, serve_logs_s=ns.serve_logs,
        steer=None if ns.steer is None else Path(ns.steer),
        events=None if ns.events is None else Path(ns.events))


def cli(argv: list[str] | None = None) -> int:
    """``python -m agents.drone ...``: the flags of ``swarm agent`` (what ``swarm
    launch`` starts per drone), without loading the whole command line."""
    parser = argparse.ArgumentParser(prog="python -m agents.drone",
                                     description="Run one drone against a launch.")
    add_agent_arguments(parser)
    ns = parser.parse_args(argv)
    try:
        opts = options_from_args(ns)
    except ValueError as exc:
        parser.error(str(exc))  # (exits 2, as swarm agent does)
    return main(opts)


if __name__ == "__main__":
    sys.exit(cli())
