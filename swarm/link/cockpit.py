"""The launcher's hand on a lock-step launch: pause, resume, step, set the speed, and act
(lose a drone, throw a gust, change the shape) at a tick every drone agrees on.

It works by a gate. The launcher publishes the last exchange tick a drone may fly
(:class:`swarm.link.messages.GateMessage`); each drone, told so by the launch's start
(``Command.START_GATED``), waits at the top of each tick until the gate lets it pass
(:class:`GateBox` holds what it heard). Running, the gate moves with the wall clock
at the chosen speed (or as fast as the drones go), never more than :attr:`RunControl.
window` ticks ahead of the slowest; paused, it stays where the fastest drone stands, so
every drone stops at the same tick; a step moves it one exchange. An action takes effect
at the tick after the highest gate ever sent, which no drone has flown, and rides in
every later gate message, so each drone takes it before that tick. Holding drones at a
gate changes when they fly, never what: the run equals ``swarm run`` with the same
actions (:func:`swarm.actions.amend`), which is how a session replays.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from typing import Literal

from swarm import actions
from swarm.actions import Action
from swarm.analysis.rundir import EventLog
from swarm.link.lockstep import SLACK_TICKS
from swarm.link.messages import GateMessage
from swarm.link.transport import Bus
from swarm.scenario import Scenario

__all__ = ["SPEEDS", "GateBox", "RunControl"]

SPEEDS = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0)
"""The paced speeds the cockpit offers (simulated seconds per wall second); None: as
fast as the drones go."""

RunState = Literal["starting", "running", "paused", "stalled", "finished"]
STALLED_AFTER_S = 2.0  # running, but the slowest drone has not moved for this long [s]
HEARTBEAT_S = 0.25  # the gate goes out at least this often, changed or not [s]
PERIOD_S = 0.01  # how often the gate is worked out [s]
# ... when the drones pace themselves (real time at 1x): the gate runs half a second
# ahead of them, so ten times a second keeps it ahead (every wake-up is CPU that the
# --web launcher spends)
SELF_PACED_PERIOD_S = 0.1


class GateBox:
    """A drone's (or a shard's) end of the gate: the newest gate message, put on the
    transport's thread and read on the loop's, and when one last came."""

    def __init__(self) -> None:
        self._msg: GateMessage | None = None
        self._lock = threading.Lock()
        self.moved = threading.Event()  # set by every gate message (and by a control)
        self._heard = math.inf  # monotonic time of the last gate message (none yet)

    def put(self, msg: GateMessage) -> None:
        """A gate message (transport thread): the newest is kept."""
        with self._lock:
            if self._msg is None or msg.seq > self._msg.seq:
                self._msg = msg
            self._heard = time.monotonic()
        self.moved.set()

    def newest(self) -> GateMessage | None:
        with self._lock:
            return self._msg

    def started(self) -> None:
        """The run started: silence is counted from now if no gate came yet."""
        with self._lock:
            self._heard = min(self._heard, time.monotonic())

    def silent_s(self) -> float:
        """Seconds since the last gate message (or the start)."""
        with self._lock:
            return time.monotonic() - self._heard


class RunControl:
    """The gate of one lock-step launch and the actions taken on it.

    Args:
        scenario: the scenario the drones fly (with the actions replayed from a file
            already folded in).
        bus: the launcher's bus.
        run_id: the launch's run id.
        ticks: the newest tick of each drone still flying (the launcher's recorder).
        events: the run's event log (each action goes there).
        speed: the start speed: one of :data:`SPEEDS`, or None (as fast as it goes).
        paused: start paused (at tick 0).
        realtime: the drones pace to the wall clock themselves (``--realtime``): the gate
            only holds them (a pause, a step, a speed below 1x); none above 1x, nor
            None.
    """

    def __init__(self, scenario: Scenario, bus: Bus, run_id: str,
                 ticks: Callable[[], dict[int, int]], events: EventLog,
                 speed: float | None = 1.0, paused: bool = False,
                 realtime: bool = False) -> None:
        self.realtime = realtime
        self.speeds: tuple[float | None, ...] = (
            tuple(x for x in SPEEDS if x <= 1.0) if realtime else (*SPEEDS, None))
        self._check(speed)
        self.scenario, self.flown = scenario, scenario
        self.bus, self.run_id, self._events = bus, run_id, events
        self.ticks = ticks  # (the newest tick of each drone still flying)
        self.speed = speed
        self.last_tick = -(-scenario.steps // scenario.comm_every)  # its STOPPING state's
        # How far ahead of the slowest drone the gate may run: half a second of
        # simulated time (and at least the lock-step slack); what an action waits at most
        # when the run goes as fast as it can.
        self.window = max(SLACK_TICKS, math.ceil(0.5 * scenario.comm_hz))
        self.actions: list[Action] = []
        self.on_action: list[Callable[[Action], None]] = []  # (the star's coordinator)
        self.refused = 0  # actions refused (a bad drone, a tick past the end)
        self._lock = threading.Lock()
        self._paused = paused
        self._held = 0  # the gate while paused
        self._issued = 0  # the highest gate sent
        self._origin: tuple[float, int] | None = None  # (wall, tick) the pacing runs from
        self._seq = 0
        self._sent_at = -math.inf
        self._progress = (-1, time.monotonic())  # (slowest tick, when it last moved)
        self._rate: list[tuple[float, int]] = []  # (wall, slowest tick), the last second
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._closed = False  # the run is over: the bus may be gone
        self._publish(0)

    # ------------------------------------------------------------------ the run
    def begin(self) -> None:
        """The run starts now: the gate moves from here (the launcher calls it at start)."""
        with self._lock:
            self._origin = (time.monotonic(), 0)
        self._thread = threading.Thread(target=self._loop, name="gate", daemon=True)
        self._thread.start()

    def close(self) -> None:
        """Stop moving the gate, and let every drone run to its end; later controls and
        actions do nothing (an action is refused)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        with self._lock:
            self._publish(self.last_tick)
            self._closed = True

    # ------------------------------------------------------------------ controls
    @property
    def paused(self) -> bool:
        return self._paused

    @property
    def gate(self) -> int:
        """The last tick the drones may fly now."""
        with self._lock:
            return self._current()

    def pause(self) -> None:
        """Hold every drone at the tick after the fastest one's (all stop there)."""
        with self._lock:
            if not self._paused:
                fastest = max(self.ticks().values(), default=0)
                self._held = min(self._issued, fastest + 1)
                self._paused = True
                self._publish(self._held)

    def resume(self) -> None:
        with self._lock:
            if self._paused:
                self._paused = False
                self._origin = (time.monotonic(), self._held)

    def step(self, exchanges: int = 1) -> None:
        """Paused: let every drone fly ``exchanges`` more exchanges (a no-op running)."""
        with self._lock:
            if self._paused:
                self._held = min(self._held + max(int(exchanges), 0), self.last_tick)
                self._publish(self._held)

    def set_speed(self, speed: float | None) -> None:
        """Pace at ``speed`` (one of :attr:`speeds`) from now, or None: unpaced."""
        self._check(speed)
        with self._lock:
            self.speed = speed
            self._origin = (time.monotonic(), self._gate_now())

    def act(self, make: Callable[[Scenario, int], Action], source: str = "browser") -> Action:
        """Take an action at the first tick no drone has flown: ``make(scenario, tick)``
        builds it (:func:`swarm.actions.lose`, ``gust``, ``shape``). It is logged in the
        run's events and sent with the gate.

        Raises:
            ValueError: the action cannot be flown (a drone lost twice, a tick past the
                end); it is counted in :attr:`refused` and nothing changes.
        """
        with self._lock:
            tick = self._issued + 1
            try:
                if self._closed or self.bus.closed:
                    raise ValueError("the run is over")
                a = make(self.flown, tick)
                flown = actions.amend(self.flown, [a])
            except ValueError as exc:
                self.refused += 1
                raise ValueError(str(exc)) from None
            self.flown = flown
            self.actions.append(a)
            self._events.add(**actions.as_event(self.scenario, a, source))
            for hook in self.on_action:
                hook(a)
            self._publish(self._held if self._paused else self._issued)
        return a

    # ------------------------------------------------------------------ what it shows
    def status(self) -> dict[str, object]:
        """``state`` (starting, running, paused, stalled, finished), ``t`` the slowest drone's
        simulated time [s], ``gate_t`` the gate's [s], ``speed`` (None: unpaced),
        ``real_time_factor`` (simulated seconds a wall second over the last one; None
        until known), ``actions`` taken and ``refused``."""
        with self._lock:
            ticks = self.ticks()
            slowest = min(ticks.values(), default=self.last_tick)
            period = self.scenario.comm_every * self.scenario.dt_s
            state: RunState
            if self._origin is None:  # (the drones load; none has flown)
                state, slowest = "starting", 0
            elif not ticks or slowest >= self.last_tick:
                state = "finished"
            elif self._paused:
                state = "paused"
            elif time.monotonic() - self._progress[1] > STALLED_AFTER_S:
                state = "stalled"
            else:
                state = "running"
            rtf = None
            if len(self._rate) >= 2 and self._rate[-1][0] > self._rate[0][0]:
                (w0, k0), (w1, k1) = self._rate[0], self._rate[-1]
                if k1 >= k0 >= 0:
                    rtf = (k1 - k0) * period / (w1 - w0)
            gate = self._held if self._paused else self._issued
            return {"state": state, "t": max(slowest, 0) * period, "gate_t": gate * period,
                    "speed": self.speed, "real_time_factor": rtf,
                    "actions": len(self.actions), "refused": self.refused}

    # ------------------------------------------------------------------ inside
    def _check(self, speed: float | None) -> None:
        if speed not in self.speeds:
            why = " (a real-time run goes no faster than 1x)" if self.realtime else ""
            raise ValueError(f"speed: expected one of {list(self.speeds)}{why} (None: as "
                             f"fast as it goes), got {speed!r}")

    def _gate_now(self) -> int:
        """Where the gate should be now (call with the lock held)."""
        if self._paused:
            return self._held
        ticks = self.ticks()
        slowest = min(ticks.values(), default=0)
        cap = max(slowest, 0) + self.window
        if self._self_paced():
            return cap  # (the gate only stays ahead)
        if self.speed is None or self._origin is None:
            return cap if self._origin is not None else 0
        wall0, tick0 = self._origin
        paced = tick0 + math.floor((time.monotonic() - wall0) * self.speed
                                   * self.scenario.comm_hz)
        if paced > cap:  # the drones are slower than the pace: it restarts from them
            self._origin = (time.monotonic(), cap)
            return cap
        return paced

    def _loop(self) -> None:
        while not self._stop.wait(SELF_PACED_PERIOD_S if self._self_paced() else PERIOD_S):
            if self.bus.closed:
                return  # (the run ended under it, a launch's teardown: nobody to gate)
            with self._lock:
                self._track()
                gate = self._gate_now()
                # (running, it only moves on; drones that pace themselves need it only
                # to stay ahead: it goes out a quarter window at a time, not every tick)
                step = max(1, self.window // 4) if self._self_paced() else 1
                if (gate >= self._current() + step
                        or time.monotonic() - self._sent_at > HEARTBEAT_S):
                    try:
                        self._publish(gate)
                    except RuntimeError:
                        if not self.bus.closed:
                            raise
                        return  # (it closed since the check above)

    def _self_paced(self) -> bool:
        """Running in real time at 1x: the drones' own clocks set the pace."""
        return (self.realtime and self.speed == 1.0 and self._origin is not None
                and not self._paused)

    def _current(self) -> int:
        return self._held if self._paused else self._issued

    def _track(self) -> None:
        """Progress and rate of the slowest drone (call with the lock held)."""
        ticks = self.ticks()
        if not ticks:
            return
        slowest = min(ticks.values())
        now = time.monotonic()
        if slowest != self._progress[0] or self._paused or slowest >= self._issued:
            self._progress = (slowest, now)  # (held at the gate is not stalled)
        self._rate = [*(r for r in self._rate if now - r[0] <= 1.0), (now, slowest)]

    def _publish(self, gate: int) -> None:
        """Send the gate ``gate`` with every action so far (call with the lock held)."""
        if self._closed or self.bus.closed:  # (the run is over: the gate has no drones)
            return
        gate = min(max(gate, 0), self.last_tick)
        if not self._paused:
            gate = max(gate, self._issued)  # (running, it never goes back)
        self._issued = max(self._issued, gate)
        self._seq += 1
        self._sent_at = time.monotonic()
        self.bus.publish_gate(GateMessage(self.run_id, self._seq, gate,
                                          tuple(a.as_json() for a in self.actions)))


def check_speed(speed: float | None) -> None:
    if speed is not None and speed not in SPEEDS:
        raise ValueError(f"speed: expected one of {list(SPEEDS)} or None (as fast as it "
                         f"goes), got {speed!r}")
