"""The live view's steering target: a gizmo (viser's transform controls) that a person
drags; where it is, the leader is sent, as position setpoints of the steering stream
(:mod:`swarm.formation.steering` checks and limits them in the drone, and logs each one applied).

While it is dragged it sends at most one setpoint every ``min_interval_s``, and always
one where the drag ends. Until it is first dragged it shows where the drone is sent: it
follows the drone's reference (:meth:`SteerTarget.follow`, on each of the view's frames),
so a person finds it at the drone however far the plan has taken the swarm.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import viser

from swarm.formation import trajectory
from swarm.link.messages import SteerMessage
from swarm.scenario import Scenario
from swarm.setpoints import SetpointKind


class SteerTarget:
    """The gizmo of one steerable drone (default: the leader) of a live run.

    Args:
        server: the view's viser server.
        bus: the run's bus (it has ``publish_steer``).
        run_id: the run's id.
        scenario: the run's scenario: where the gizmo starts (the drone's first point of
            the plan) and which drone it steers.
        drone_id: the drone to steer (default: the leader).
        min_interval_s: the shortest time between two setpoints while dragging [s].
        allow: whether a browser (its client id) may steer (the cockpit's control token;
            None: every browser may).
    """

    def __init__(self, server: viser.ViserServer, bus: Any, run_id: str, scenario: Scenario,
                 drone_id: int | None = None, min_interval_s: float = 0.1,
                 allow: Callable[[int | None], bool] | None = None) -> None:
        self.bus, self.run_id = bus, run_id
        self.drone_id = scenario.formation.leader if drone_id is None else drone_id
        start = trajectory.evaluate(scenario.trajectory, np.zeros(1))[0, 0:3]
        index = scenario.drone_ids.index(self.drone_id)
        lead = scenario.drone_ids.index(scenario.formation.leader)
        offset = (np.asarray(scenario.drones[index].offset_m)
                  - np.asarray(scenario.drones[lead].offset_m))
        self.handle = server.scene.add_transform_controls(
            "/steer/target", scale=0.8, disable_rotations=True,
            position=start + offset)
        self.min_interval_s = min_interval_s
        self.sent = 0
        self.taken = False  # dragged once: it stays where the drone was sent
        self._last = -np.inf
        self._lock = threading.Lock()
        # (one callback for the whole drag: phases "start", "update" and "end")
        self.allow = allow
        self.handle.on_update(self._dragged)

    def _dragged(self, event: Any) -> None:
        if self.allow is not None and not self.allow(getattr(event, "client_id", None)):
            return  # (counted by allow; the gizmo stays where the drone was sent)
        self.moved(final=getattr(event, "phase", "") == "end")

    def follow(self, frame: Any) -> None:
        """Until the gizmo is first dragged, put it at the steered drone's reference in
        ``frame`` (a :class:`~web.model.Frame`), if that moved by more than a millimetre
        (a paused swarm sends nothing)."""
        if self.taken:
            return
        rows = np.flatnonzero(np.asarray(frame.drone_ids) == self.drone_id)
        if rows.size == 0:
            return
        ref = np.asarray(frame.reference[rows[0]], dtype=float)
        if np.isfinite(ref).all() and np.abs(ref - np.asarray(self.handle.position)).max() > 1e-3:
            self.handle.position = ref

    def moved(self, final: bool = False) -> None:
        """Send the gizmo's position as a setpoint (counted in :attr:`sent`), unless one
        went less than ``min_interval_s`` ago and the drag goes on."""
        now = time.monotonic()
        self.taken = True
        with self._lock:
            if not final and now - self._last < self.min_interval_s:
                return
            self._last = now
            self.sent += 1
            seq = self.sent
        x, y, z = (float(v) for v in self.handle.position)
        self.bus.publish_steer(SteerMessage(self.run_id, self.drone_id, SetpointKind.POSITION,
                                            (x, y, z), seq, time.time()))
