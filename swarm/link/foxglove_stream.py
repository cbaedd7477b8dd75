"""A live run on Foxglove's topics: ``swarm launch --foxglove [PORT]``, ``--mcap FILE``.

:class:`FoxgloveStream` hears every drone's states on a bus, as the web view does, and
logs each on the topics ``swarm export`` writes (:mod:`swarm.analysis.export`): ``/tf``
(one ``foxglove.FrameTransforms`` a state), ``/drone_<id>/pose``, ``/drone_<id>/series``
(the fields a state message carries: position, velocity, attitude, reference, tracking
error, rotor speeds, LESO estimates, leader, alive) and ``/events`` (a drone lost or
back). It logs them to the Foxglove SDK's WebSocket server on 127.0.0.1 (Foxglove and
Lichtblick connect to ``ws://127.0.0.1:PORT``), to an MCAP file, or both. Log time, as
in an export: the run's start epoch plus the state's simulated time.
"""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import numpy as np

from swarm.analysis.export import (
    DRONE_SAMPLE,
    NS,
    foxglove_sdk,
    json_attitude,
    json_leso,
    json_number,
    json_xyz,
)
from swarm.link.messages import Bit, StateMessage
from swarm.link.transport import Bus
from swarm.model.dynamics import quat_wxyz_from_euler
from swarm.scenario import Scenario

__all__ = ["FoxgloveStream"]



class FoxgloveStream:
    """Every drone's states on ``bus`` as Foxglove topics, live.

    Args:
        bus: the launcher's bus (or an in-process one).
        scenario: the run's scenario (its drones).
        port: serve them on Foxglove's WebSocket protocol at ``host:port`` (0: any free
            port; None: no server).
        host: the address the server binds (127.0.0.1 unless asked).
        mcap: also record them to this MCAP file (None: no file).
        monitor: hear the monitor copies (a mesh launch) rather than the states.
        epoch_ns: the log time of simulated time 0 (default: the first state's: the
            sender's wall clock less its simulated time).

    Raises:
        ExportError: the foxglove extra is missing.
    """

    def __init__(self, bus: Bus, scenario: Scenario, *, port: int | None = None,
                 host: str = "127.0.0.1", mcap: Path | None = None, monitor: bool = False,
                 epoch_ns: int | None = None) -> None:
        foxglove = foxglove_sdk("--foxglove and --mcap")
        ch, m = foxglove.channels, foxglove.messages
        self._m = m
        self.epoch_ns = None if epoch_ns is None else int(epoch_ns)
        self._ctx = foxglove.Context()
        self._lock = threading.Lock()
        self.logged = 0  # states logged
        self._writer = (None if mcap is None
                        else foxglove.open_mcap(mcap, allow_overwrite=True, context=self._ctx))
        self.server = (None if port is None else foxglove.start_server(
            name=f"swarm {scenario.name}", host=host, port=port, context=self._ctx))
        schema = foxglove.Schema(name="swarm.DroneSample", encoding="jsonschema",
                                 data=json.dumps(DRONE_SAMPLE).encode())
        ids = scenario.drone_ids
        self._tf = ch.FrameTransformsChannel("/tf", context=self._ctx)
        self._pose = {d: ch.PoseInFrameChannel(f"/drone_{d}/pose", context=self._ctx)
                      for d in ids}
        self._series = {d: foxglove.Channel(f"/drone_{d}/series", schema=schema,
                                            message_encoding="json", context=self._ctx)
                        for d in ids}
        self._log = ch.LogChannel("/events", context=self._ctx)
        self._t = 0.0  # the newest simulated time heard [s]
        self._closed = False
        (bus.subscribe_monitor if monitor else bus.subscribe_states)(self._on_state)
        bus.watch_alive(self._on_alive)

    @property
    def port(self) -> int | None:
        return None if self.server is None else int(self.server.port)

    def _on_state(self, msg: StateMessage) -> None:
        m = self._m
        d = int(msg.drone_id)
        if d not in self._pose or self._closed:
            return
        x = np.asarray(msg.state, dtype=np.float64)
        if self.epoch_ns is None:
            wall = float(getattr(msg, "wall_s", 0.0) or 0.0) or time.time()
            self.epoch_ns = round(wall * NS) - round(float(msg.t) * NS)
        stamp = self.epoch_ns + round(float(msg.t) * NS)
        ts = m.Timestamp(sec=stamp // NS, nsec=stamp % NS)
        w, qx, qy, qz = (float(v) for v in quat_wxyz_from_euler(x[6], x[7], x[8]))
        px, py, pz = (float(v) for v in x[0:3])
        name = f"drone_{d}"
        ref = np.asarray(msg.reference, dtype=np.float64)
        with self._lock:
            self._t = max(self._t, float(msg.t))
            self._tf.log(m.FrameTransforms(transforms=[m.FrameTransform(
                timestamp=ts, parent_frame_id="world", child_frame_id=name,
                translation=m.Vector3(x=px, y=py, z=pz),
                rotation=m.Quaternion(x=qx, y=qy, z=qz, w=w))]), log_time=stamp)
            self._pose[d].log(m.PoseInFrame(timestamp=ts, frame_id="world", pose=m.Pose(
                position=m.Vector3(x=px, y=py, z=pz),
                orientation=m.Quaternion(x=qx, y=qy, z=qz, w=w))), log_time=stamp)
            self._series[d].log({
                "t": float(msg.t), "alive": not msg.flags & Bit.CRASHED,
                "leader": bool(msg.flags & Bit.LEADER), "position": json_xyz(x[0:3]),
                "velocity": json_xyz(x[3:6]), "reference": json_xyz(ref),
                "attitude": json_attitude(x),
                "tracking_error_m": json_number(float(np.linalg.norm(x[0:3] - ref))),
                "rotor_speed_rad_s": [json_number(v) for v in msg.rotor_speed],
                "leso": json_leso(msg.disturbance)},
                log_time=stamp)
            self.logged += 1

    def _on_alive(self, drone_id: int, alive: bool) -> None:
        if self._closed or int(drone_id) not in self._pose:
            return
        m = self._m
        with self._lock:
            stamp = (self.epoch_ns or time.time_ns()) + round(self._t * NS)
            what = "back" if alive else "lost (liveliness)"
            self._log.log(m.Log(timestamp=m.Timestamp(sec=stamp // NS, nsec=stamp % NS),
                                level=m.LogLevel.Info if alive else m.LogLevel.Warning,
                                name="drone_back" if alive else "drone_lost",
                                message=f"drone {drone_id}: {what}"), log_time=stamp)

    def close(self) -> None:
        """Stop the server and finish the file (idempotent)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        if self.server is not None:
            self.server.stop()
        if self._writer is not None:
            if self.epoch_ns is not None:
                self._writer.write_metadata("swarm.run", {
                    "epoch_ns": str(self.epoch_ns),
                    "time_base": "log time = epoch_ns + simulated time t (the first state's "
                                 "sender's wall clock less its t)"})
            self._writer.close()
