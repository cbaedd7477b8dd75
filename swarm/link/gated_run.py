"""An in-process run flown one exchange at a time under the cockpit's gate: ``swarm run
--web``.

The loop is the Python path of :func:`swarm.engine.sim.fly` (:func:`fly_chunk`, every
drone in one :class:`DroneSet`), with what a gated drone process does around each
exchange tick (``agents/drone.py``): wait until the gate (:class:`swarm.link.cockpit.
RunControl`) lets the tick fly, take the actions that came with it
(:func:`swarm.actions.amend`: the scenario, references and wind from their ticks on) and
the steering stream's setpoints, and publish every drone's state on an in-process bus,
where the live view hears them. Each drone holds its own liveliness token there, given
up when it is lost, as a drone process's goes when it exits. Held at the gate, the run
changes when it flies, never what: it equals ``swarm run`` with the same actions and
setpoints (``swarm run S --events RUN_DIR``).
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from swarm import actions
from swarm.engine.logs import Logs
from swarm.engine.sim import DroneSet, RunResult, fly_chunk, results
from swarm.formation.consensus import Coupling
from swarm.formation.references import References
from swarm.formation.steering import Steering, recorded
from swarm.link.messages import Flags, GateMessage, SteerMessage, own_state
from swarm.link.transport import InProcessHub
from swarm.scenario import Scenario
from swarm.setpoints import Setpoint

__all__ = ["GatedRun"]

WAIT_S = 0.2  # the longest a wait at the gate goes without looking at the stop flag [s]


class GatedRun:
    """Every drone of ``scenario`` in this process, flown as far as the gate allows.

    Args:
        scenario: what to fly.
        hub: the in-process hub the view, the cockpit and the steering target are on.
        run_id: the run's id on the hub.
        kind: the inner loops (None: the scenario's).
        coupling: how followers get their references.
        setpoints: setpoints to replay at their ticks besides the live ones (None: the
            scenario's recorded steering, if any).
    """

    def __init__(self, scenario: Scenario, hub: InProcessHub, run_id: str,
                 kind: str | None = None, coupling: Coupling = "consensus",
                 setpoints: Sequence[Setpoint] | None = None) -> None:
        ctrl = scenario.controller if kind is None else replace(scenario.controller, kind=kind)
        self.ctrl, self.coupling, self.run_id = ctrl, coupling, run_id
        self.drones = DroneSet([scenario], [ctrl])
        replayed = recorded(scenario) if setpoints is None else setpoints
        self.pilot = Steering(scenario, replayed) if scenario.steerable_ids else None
        self.refs = References(scenario, coupling, steering=self.pilot)
        self.tick = 0  # the exchange tick the loop stands at
        # One bus per drone (its token, its states) and one that hears the launcher's side
        self._buses = {d: hub.bus(run_id) for d in scenario.drone_ids}
        for d, bus in self._buses.items():
            bus.declare_alive(d, timeout_s=0.0)
        self._ear = hub.bus(run_id)
        self._gate: GateMessage | None = None
        self._gate_moved = threading.Condition()
        self._actions_taken = 0
        self._setpoints: queue.SimpleQueue[SteerMessage] = queue.SimpleQueue()
        self._ear.subscribe_gate(self._on_gate)
        self._ear.subscribe_steer(self._setpoints.put)
        self.refused: list[str] = []  # actions that could not be flown, and why

    @property
    def scenario(self) -> Scenario:
        """The scenario as flown so far (the actions taken folded in)."""
        return self.refs.scenario

    def ticks(self) -> dict[int, int]:
        """The tick each drone still flying stands at (the cockpit's ``ticks``)."""
        ids = self.scenario.drone_ids
        return {ids[i]: self.tick for i in range(len(ids)) if not self.drones.halted[i]}

    # ------------------------------------------------------------------ the bus side
    def _on_gate(self, msg: GateMessage) -> None:
        with self._gate_moved:
            if self._gate is None or msg.seq > self._gate.seq:
                self._gate = msg
            self._gate_moved.notify_all()

    def _wait_gate(self, stop: threading.Event) -> bool:
        """Wait until the gate lets :attr:`tick` fly, taking the actions it carries;
        False if ``stop`` was set first."""
        while not stop.is_set():
            with self._gate_moved:
                gate = self._gate
                if gate is None or gate.gate < self.tick:
                    self._gate_moved.wait(WAIT_S)
            if gate is not None:
                self._take_actions(gate.actions)
                if gate.gate >= self.tick:
                    return True
        return False

    def _take_actions(self, told: tuple[dict, ...]) -> None:
        new = []
        for obj in told[self._actions_taken:]:
            try:
                a = actions.from_json(obj, self.scenario, "gate")
            except ValueError as exc:
                self.refused.append(str(exc))
                continue
            if a.tick < self.tick:  # (the cockpit sends each for a tick no drone flew)
                self.refused.append(f"{a.describe()} for tick {a.tick}, at tick {self.tick}")
                continue
            new.append(a)
        self._actions_taken = len(told)
        if new:
            flown = actions.amend(self.scenario, new)
            self.refs.amend(flown)
            self.drones.amend_wind([flown])

    def _publish(self, flags: int = 0) -> None:
        """Every flying drone's state now, on its own bus."""
        s, d = self.scenario, self.drones
        row = max(d.step - 1, 0) // s.log_every
        kin = d.exchanged()
        for i, drone_id in enumerate(s.drone_ids):
            if d.halted[i] and d.crash_step[i] < 0:
                continue
            f = flags | (Flags.LEADER if self.refs.graph.leader == i else 0) | (
                Flags.CRASHED if d.crash_step[i] >= 0 else 0)
            self._buses[drone_id].publish_state(own_state(
                self.run_id, drone_id, self.tick, d.step * s.dt_s, d.x[i],
                d.views.disturbance_estimate[row, i], d.views.reference[row, i],
                d.views.rotor_speed[row, i], kin[i, 6:9], f, time.time(),
                self.refs.frame_heading(i, d.step)))

    # ------------------------------------------------------------------ the run
    def fly(self, stop: threading.Event) -> RunResult:
        """Fly to the end, or until ``stop`` is set or a drone crashes; the result holds
        what was flown (an interrupted run's scenario ends where it stopped)."""
        s, d = self.scenario, self.drones
        while d.step < s.steps and not d.halted.all():
            if not self._wait_gate(stop):
                break
            self._publish()
            while not self._setpoints.empty() and self.pilot is not None:
                m = self._setpoints.get()  # (one for a drone nobody steers: refused, counted)
                self.pilot.take(self.tick, m.drone_id, m.kind, m.value)
            was = d.halted.copy()
            fly_chunk(d, [self.refs], self.refs.chunk)
            if not d.crashes():  # (a crash halts them all: the run is over)
                for i in np.flatnonzero(d.halted & ~was):  # lost now: its token goes
                    self._buses[self.scenario.drone_ids[i]].close()
            self.tick += 1
            s = self.scenario
        self._publish(Flags.STOPPING)
        result = results(d, [self.refs], [self.ctrl], self.coupling, [self.pilot])[0]
        if d.step < s.steps and not d.crashes():
            result = _cut(result, d.step)
        return result

    def close(self) -> None:
        for bus in (*self._buses.values(), self._ear):
            bus.close()


def _cut(result: RunResult, step: int) -> RunResult:
    """``result`` as if its scenario had ended at tick ``step`` (an interrupted run)."""
    s = result.scenario
    rows = max(step // s.log_every, 1)
    lg = result.logs
    cut = Logs(lg.t[:rows], **{k: v[:rows] for k, v in lg.arrays().items()})
    return replace(result, scenario=replace(s, duration_s=rows * s.log_every * s.dt_s),
                   logs=cut, leader=result.leader[:rows])
