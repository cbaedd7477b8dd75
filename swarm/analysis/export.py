"""``swarm export RUN_DIR --mcap [FILE]``: a run, a launch or a compare directory as an
MCAP recording, for Foxglove, Lichtblick and PlotJuggler (and, with ``ros2=True``, for
``ros2 bag play``).

Time: each message's log time is the run's start epoch plus the simulated time ``t`` of
its sample, in nanoseconds. The epoch is the wall clock of the run's ``start`` event
(that of a compare directory's first run, so its controllers share one clock), and the
file's ``swarm.run`` metadata states it (``epoch_ns``, ``time_base``).

Topics, under ``/<controller>`` for each run of a compare directory:

* ``/tf``: ``foxglove.FrameTransforms``, world -> ``drone_<id>`` for the drones alive at
  each logged sample;
* ``/drone_<id>/pose``: ``foxglove.PoseInFrame`` in ``world``, at each sample it is alive;
* ``/drone_<id>/series``: JSON (schema ``swarm.DroneSample``) at every sample: reference,
  formation, tracking and spacing errors, rotor speeds, LESO estimates, wind, saturation
  and alive (NaN: null);
* ``/swarm/series``: JSON (``swarm.SwarmSample``): the leader, the RMS formation and
  tracking errors over the alive followers and drones;
* ``/scene``: ``foxglove.SceneUpdate`` at most :data:`SCENE_HZ`: the drones (the leader
  in gold, lost ones grey), their slots, the graph's edges and the wind at each drone;
* ``/events``: ``foxglove.Log``, one per event (losses, handovers, steering, faults).

The scenario, the manifest and the metrics go in as attachments. With ``ros2=True``
the file holds ROS 2 messages instead, CDR-encoded by rosbags with their definitions
(the ``ros2`` MCAP profile, what ``ros2 bag play`` reads): ``/drone_<id>/pose`` as
``geometry_msgs/msg/PoseStamped``, ``/drone_<id>/odom`` as ``nav_msgs/msg/Odometry`` and
``/tf`` as ``tf2_msgs/msg/TFMessage``.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from swarm.analysis import report, rundir
from swarm.analysis.compare import CONTROLLERS as COMPARE_CONTROLLERS
from swarm.formation.slots import world_offsets
from swarm.model.dynamics import quat_wxyz_from_euler
from swarm.scenario import Scenario

__all__ = ["SCENE_HZ", "ExportError", "RunSeries", "export_mcap", "foxglove_sdk",
           "json_attitude", "json_leso", "json_number", "json_xyz", "runs_of"]

SCENE_HZ = 10.0  # the scene's rate at most [Hz] (poses and series go at the log rate)
FOXGLOVE_EXTRA = "pip install 'ladrc-swarm[foxglove]'"
NS = 1_000_000_000

DRONE_SAMPLE = {  # the JSON schema of /drone_<id>/series (null: not known, or lost)
    "title": "swarm.DroneSample", "type": "object",
    "properties": {
        "t": {"type": "number", "description": "simulated time [s]"},
        "alive": {"type": "boolean"},
        "leader": {"type": "boolean"},
        "position": {"$ref": "#/$defs/xyz"}, "velocity": {"$ref": "#/$defs/xyz"},
        "reference": {"$ref": "#/$defs/xyz"},
        "attitude": {"type": "object", "description": "[rad]", "properties": {
            k: {"type": ["number", "null"]} for k in ("pitch", "roll", "yaw")}},
        "formation_error_m": {"type": ["number", "null"]},
        "tracking_error_m": {"type": ["number", "null"]},
        "spacing_error_m": {"type": ["number", "null"]},
        "rotor_speed_rad_s": {"type": "array", "items": {"type": ["number", "null"]}},
        "leso": {"type": "object", "description": "LESO total-disturbance estimates",
                 "properties": {k: {"type": ["number", "null"]}
                                for k in ("z", "pitch", "roll", "yaw")}},
        "wind": {"$ref": "#/$defs/xyz"},
        "saturation": {"type": "integer", "description": "the allocation's limit bits"},
    },
    "$defs": {"xyz": {"type": "object", "properties": {
        k: {"type": ["number", "null"]} for k in ("x", "y", "z")}}},
}
SWARM_SAMPLE = {
    "title": "swarm.SwarmSample", "type": "object",
    "properties": {
        "t": {"type": "number"},
        "leader_id": {"type": "integer", "description": "-1: none (all hold)"},
        "alive": {"type": "integer", "description": "drones alive"},
        "rms_formation_error_m": {"type": ["number", "null"]},
        "rms_tracking_error_m": {"type": ["number", "null"]},
    },
}


class ExportError(ValueError):
    """What cannot be exported, in one line (a missing extra, a directory that is not a
    run)."""


@dataclass(frozen=True)
class RunSeries:
    """One run's samples, as exported (drones in the run's order)."""

    path: Path
    prefix: str  # the topic prefix: "" for a run, "/<controller>" in a compare directory
    scenario: Scenario
    manifest: dict
    events: list[dict]
    t: np.ndarray  # (T,) [s]
    ids: np.ndarray  # (N,)
    state: np.ndarray  # (T, N, 12)
    quat: np.ndarray  # (T, N, 4) w, x, y, z
    reference: np.ndarray  # (T, N, 3)
    rotor_speed: np.ndarray  # (T, N, 4)
    leso: np.ndarray  # (T, N, 4)
    wind: np.ndarray  # (T, N, 3)
    saturation: np.ndarray  # (T, N)
    alive: np.ndarray  # (T, N) bool
    leader: np.ndarray  # (T,) the leader's column (-1: none)
    formation: np.ndarray  # (T, N) [m]
    tracking: np.ndarray  # (T, N) [m]
    spacing: np.ndarray  # (T, N) [m]
    slots: np.ndarray  # (T, N, 3): each drone's slot about the leader [m] (NaN: none)
    edges: list[list[int]]  # the graph's (talker, listener) id pairs
    epoch_ns: int  # the wall clock of its start [ns]


def runs_of(path: str | Path) -> list[RunSeries]:
    """The runs of a run directory (one) or of a compare directory (one per controller).

    Raises:
        ExportError: ``path`` is neither.
    """
    p = Path(path)
    if (p / "trajectory.npz").exists():
        return [_series(p, "")]
    subs = [p / c for c in COMPARE_CONTROLLERS if (p / c / "trajectory.npz").exists()]
    if not subs:
        raise ExportError(f"{p}: not a run directory (no trajectory.npz) nor a compare "
                          f"directory (none of {', '.join(c + '/' for c in COMPARE_CONTROLLERS)})")
    return [_series(q, f"/{q.name}") for q in subs]


def _series(path: Path, prefix: str) -> RunSeries:
    run = rundir.read_run(path)
    s = rundir.flown_scenario(path)
    a = run.arrays
    ids = a["drone_ids"].astype(np.int64)
    if sorted(ids.tolist()) != sorted(s.drone_ids):
        raise ExportError(f"{path}: trajectory.npz names other drones than scenario.toml")
    order = [list(ids).index(d) for d in s.drone_ids]  # scenario order -> the run's columns
    t = a["t"].astype(np.float64)
    state = a["state"].astype(np.float64)
    alive = a["alive"].astype(bool) & np.isfinite(state[:, :, 0])
    lead_s = rundir.leaders_of(run, s)  # (T,) scenario indices
    leader = np.array([order[i] if i >= 0 else -1 for i in lead_s], dtype=np.int64)
    pos_s, alive_s = state[:, order, 0:3], alive[:, order]
    losses = rundir.losses_of(s, run.events)
    form = np.full(alive.shape, np.nan)
    form[:, order] = report.formation_errors(s, t, pos_s, lead_s, alive_s, losses)
    spacing = np.full(alive.shape, np.nan)
    spacing[:, order] = report.spacing_errors(s, t, pos_s, alive_s)
    tracking = np.linalg.norm(state[:, :, 0:3] - a["reference"], axis=-1)
    off = world_offsets(s, t, losses)  # (T, N, 3), scenario order
    lead_pos = np.where((lead_s >= 0)[:, None],
                        pos_s[np.arange(len(t)), np.maximum(lead_s, 0)], np.nan)
    rel = off - off[np.arange(len(t)), np.maximum(lead_s, 0)][:, None, :]
    slots = np.full(state[:, :, 0:3].shape, np.nan)
    slots[:, order] = lead_pos[:, None, :] + rel
    start = next((e for e in run.events if e.get("kind") == "start"
                  and isinstance(e.get("wall"), int | float)), None)
    epoch = round(start["wall"] * NS) if start else 0
    return RunSeries(
        path=path, prefix=prefix, scenario=s, manifest=run.manifest, events=run.events, t=t,
        ids=ids, state=state,
        quat=quat_wxyz_from_euler(state[:, :, 6], state[:, :, 7], state[:, :, 8]),
        reference=a["reference"].astype(np.float64),
        rotor_speed=a["rotor_speed"].astype(np.float64),
        leso=a["disturbance_estimate"].astype(np.float64), wind=a["wind"].astype(np.float64),
        saturation=a["saturation"].astype(np.int64), alive=alive, leader=leader,
        formation=form, tracking=tracking, spacing=spacing, slots=slots,
        edges=run.manifest.get("edges") or report.graph_edges(s), epoch_ns=epoch)


# ---------------------------------------------------------------------------- writing
def export_mcap(path: str | Path, out: str | Path | None = None, ros2: bool = False
                ) -> dict[str, Any]:
    """Write ``path`` (a run or a compare directory) as MCAP to ``out`` (default
    ``<path>/run.mcap``, or ``run-ros2.mcap`` with ``ros2``), under a temporary name
    renamed when whole.

    Returns:
        ``{"out", "messages", "topics": {topic: count}, "seconds", "epoch_ns"}``.

    Raises:
        ExportError: a missing extra, or a directory that is neither kind of run.
    """
    runs = runs_of(path)  # (before any import: a wrong directory says so first)
    epoch = runs[0].epoch_ns
    dest = Path(out) if out is not None else Path(path) / ("run-ros2.mcap" if ros2
                                                           else "run.mcap")
    dest.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{dest.stem}-", suffix=".mcap", dir=dest.parent)
    os.close(fd)
    t0 = time.perf_counter()
    try:
        counts = (_write_ros2 if ros2 else _write_foxglove)(runs, Path(tmp), epoch)
        os.replace(tmp, dest)
    finally:
        Path(tmp).unlink(missing_ok=True)
    return {"out": str(dest), "messages": sum(counts.values()), "topics": counts,
            "seconds": time.perf_counter() - t0, "epoch_ns": epoch}


def _stamp(epoch: int, t: float) -> int:
    return epoch + round(t * NS)


def json_number(x: float) -> float | None:
    """A number for a JSON message: None for NaN or an infinity (strict JSON)."""
    return float(x) if math.isfinite(x) else None


def json_xyz(v: Any) -> dict[str, float | None]:
    """A 3-vector for a JSON message (:func:`json_number` each)."""
    return {"x": json_number(v[0]), "y": json_number(v[1]), "z": json_number(v[2])}


def json_attitude(x: Any) -> dict[str, float | None]:
    """A state's ``(12,)`` attitude for a JSON message [rad]."""
    return {"pitch": json_number(x[6]), "roll": json_number(x[7]), "yaw": json_number(x[8])}


def json_leso(e: Any) -> dict[str, float | None]:
    """The LESOs' ``(4,)`` total-disturbance estimates for a JSON message."""
    return {"z": json_number(e[0]), "pitch": json_number(e[1]), "roll": json_number(e[2]),
            "yaw": json_number(e[3])}


def _drone_samples(r: RunSeries, j: int) -> Iterator[dict[str, Any]]:
    """Drone column ``j``'s JSON samples, one per logged row."""
    # (plain lists: indexing them costs a fraction of numpy's scalars)
    cols = [a[:, j].tolist() for a in (r.state, r.reference, r.rotor_speed, r.leso, r.wind)]
    errs = [a[:, j].tolist() for a in (r.formation, r.tracking, r.spacing)]
    alive, lead = r.alive[:, j].tolist(), (r.leader == j).tolist()
    sat = r.saturation[:, j].tolist()
    for k, t in enumerate(r.t.tolist()):
        x, ref, rotor, leso, wind = (c[k] for c in cols)
        yield {
            "t": t, "alive": alive[k], "leader": lead[k], "position": json_xyz(x[0:3]),
            "velocity": json_xyz(x[3:6]), "reference": json_xyz(ref),
            "attitude": json_attitude(x), "formation_error_m": json_number(errs[0][k]),
            "tracking_error_m": json_number(errs[1][k]),
            "spacing_error_m": json_number(errs[2][k]),
            "rotor_speed_rad_s": [json_number(w) for w in rotor], "leso": json_leso(leso),
            "wind": json_xyz(wind), "saturation": sat[k],
        }


def _swarm_samples(r: RunSeries) -> Iterator[dict[str, Any]]:
    n = r.alive.shape[1]
    for k in range(len(r.t)):
        lead = int(r.leader[k])
        followers = r.alive[k] & (np.arange(n) != lead)
        f, tr = r.formation[k, followers], r.tracking[k, r.alive[k]]
        yield {"t": float(r.t[k]), "leader_id": int(r.ids[lead]) if lead >= 0 else -1,
               "alive": int(r.alive[k].sum()),
               "rms_formation_error_m": json_number(math.sqrt(float(np.mean(f ** 2))))
               if f.size and np.isfinite(f).all() else None,
               "rms_tracking_error_m": json_number(math.sqrt(float(np.mean(tr ** 2))))
               if tr.size else None}


def _scene_rows(r: RunSeries) -> np.ndarray:
    """The logged rows the scene is drawn at: every ``1 / SCENE_HZ`` s or so."""
    dt = float(np.median(np.diff(r.t))) if len(r.t) > 1 else 1.0
    return np.arange(0, len(r.t), max(1, round(1.0 / (SCENE_HZ * dt))))


def foxglove_sdk(what: str = "swarm export --mcap") -> Any:
    """The Foxglove SDK's module, or an :class:`ExportError` in one line: ``what`` needs
    it, and how to install it."""
    try:
        import foxglove
    except ImportError:
        raise ExportError(f"{what} needs the Foxglove SDK: {FOXGLOVE_EXTRA}") from None
    return foxglove


def _write_foxglove(runs: list[RunSeries], tmp: Path, epoch: int) -> dict[str, int]:
    fg = foxglove_sdk()
    from foxglove import channels as ch
    from foxglove import messages as m

    ctx = fg.Context()
    counts: dict[str, int] = {}

    def count(topic: str, n: int = 1) -> None:
        counts[topic] = counts.get(topic, 0) + n

    writer = fg.open_mcap(tmp, allow_overwrite=True, context=ctx)
    drone_schema = fg.Schema(name="swarm.DroneSample", encoding="jsonschema",
                             data=json.dumps(DRONE_SAMPLE).encode())
    swarm_schema = fg.Schema(name="swarm.SwarmSample", encoding="jsonschema",
                             data=json.dumps(SWARM_SAMPLE).encode())
    try:
        for r in runs:
            p = r.prefix
            stamps = [_stamp(epoch, t) for t in r.t.tolist()]
            ts = [m.Timestamp(sec=s // NS, nsec=s % NS) for s in stamps]
            names = [f"drone_{int(d)}" for d in r.ids]
            tf = ch.FrameTransformsChannel(f"{p}/tf", context=ctx)
            poses = [ch.PoseInFrameChannel(f"{p}/{nm}/pose", context=ctx) for nm in names]
            series = [fg.Channel(f"{p}/{nm}/series", schema=drone_schema,
                                 message_encoding="json", context=ctx) for nm in names]
            swarm = fg.Channel(f"{p}/swarm/series", schema=swarm_schema,
                               message_encoding="json", context=ctx)
            pos, q, alive = r.state[:, :, 0:3].tolist(), r.quat.tolist(), r.alive.tolist()
            for k, stamp in enumerate(stamps):
                frames = []
                for j, nm in enumerate(names):
                    if not alive[k][j]:
                        continue
                    x, y, z = pos[k][j]
                    w, qx, qy, qz = q[k][j]
                    frames.append(m.FrameTransform(
                        timestamp=ts[k], parent_frame_id="world", child_frame_id=nm,
                        translation=m.Vector3(x=x, y=y, z=z),
                        rotation=m.Quaternion(x=qx, y=qy, z=qz, w=w)))
                    poses[j].log(m.PoseInFrame(timestamp=ts[k], frame_id="world", pose=m.Pose(
                        position=m.Vector3(x=x, y=y, z=z),
                        orientation=m.Quaternion(x=qx, y=qy, z=qz, w=w))), log_time=stamp)
                    count(f"{p}/{nm}/pose")
                tf.log(m.FrameTransforms(transforms=frames), log_time=stamp)
                count(f"{p}/tf")
            for j, nm in enumerate(names):
                for stamp, sample in zip(stamps, _drone_samples(r, j), strict=True):
                    series[j].log(sample, log_time=stamp)
                count(f"{p}/{nm}/series", len(stamps))
            for stamp, sample in zip(stamps, _swarm_samples(r), strict=True):
                swarm.log(sample, log_time=stamp)
            count(f"{p}/swarm/series", len(stamps))
            scene = ch.SceneUpdateChannel(f"{p}/scene", context=ctx)
            for k in _scene_rows(r):
                scene.log(_scene(m, r, int(k), ts[k]), log_time=stamps[k])
                count(f"{p}/scene")
            log = ch.LogChannel(f"{p}/events", context=ctx)
            for ev in r.events:
                if not isinstance(ev.get("t"), int | float):
                    continue
                stamp = _stamp(epoch, float(ev["t"]))
                who = f"drone {ev['drone_id']}: " if ev.get("drone_id") is not None else ""
                log.log(m.Log(timestamp=m.Timestamp(sec=stamp // NS, nsec=stamp % NS),
                              level=_level(m, str(ev.get("kind"))), name=str(ev.get("kind")),
                              message=f"{who}{ev.get('kind')}: {ev.get('detail', '')}"),
                        log_time=stamp)
                count(f"{p}/events")
            for name in ("scenario.toml", "manifest.json", "metrics.json"):
                f = r.path / name
                if f.exists():
                    writer.attach(log_time=epoch, create_time=epoch, name=f"{p}/{name}".lstrip("/"),
                                  media_type="application/toml" if name.endswith(".toml")
                                  else "application/json", data=f.read_bytes())
        writer.write_metadata("swarm.run", {
            "epoch_ns": str(epoch),
            "time_base": "log time = epoch_ns + simulated time t (the run's start event's "
                         "wall clock)",
            "runs": json.dumps([{"prefix": r.prefix, "scenario": r.scenario.name,
                                 "controller": str(r.manifest.get("controller", ""))}
                                for r in runs])})
    finally:
        writer.close()
    return counts


def _level(m: Any, kind: str) -> Any:
    bad = ("drone_lost", "crashed", "stalled", "start_failed", "action_refused")
    return m.LogLevel.Warning if kind in bad else m.LogLevel.Info


GOLD, BLUE, GREY = (1.0, 0.78, 0.1, 1.0), (0.2, 0.5, 0.95, 1.0), (0.55, 0.55, 0.55, 0.6)


def _scene(m: Any, r: RunSeries, k: int, stamp: Any) -> Any:
    """The scene at row ``k``: drones, slots, edges and wind arrows."""
    def color(c: tuple[float, ...]) -> Any:
        return m.Color(r=c[0], g=c[1], b=c[2], a=c[3])

    def at(p: np.ndarray, q: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)) -> Any:
        return m.Pose(position=m.Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                      orientation=m.Quaternion(w=q[0], x=q[1], y=q[2], z=q[3]))

    pos, lead = r.state[k, :, 0:3], int(r.leader[k])
    size = 0.35
    entities = []
    spheres, slots, arrows = [], [], []
    for j in range(len(r.ids)):
        if not np.isfinite(pos[j]).all():
            continue
        c = GREY if not r.alive[k, j] else GOLD if j == lead else BLUE
        spheres.append(m.SpherePrimitive(pose=at(pos[j]), size=m.Vector3(
            x=size, y=size, z=size), color=color(c)))
        if r.alive[k, j] and np.isfinite(r.slots[k, j]).all():
            slots.append(m.CubePrimitive(pose=at(r.slots[k, j]), size=m.Vector3(
                x=0.12, y=0.12, z=0.12), color=color((0.9, 0.9, 0.9, 0.5))))
        wind = r.wind[k, j]
        speed = float(np.linalg.norm(wind))
        if r.alive[k, j] and speed > 1e-6:
            arrows.append(m.ArrowPrimitive(
                pose=at(pos[j], _towards(wind / speed)), shaft_length=0.3 * speed,
                shaft_diameter=0.03, head_length=0.1, head_diameter=0.08,
                color=color((0.3, 0.85, 0.95, 0.9))))
    entities.append(m.SceneEntity(timestamp=stamp, frame_id="world", id="drones",
                                  spheres=spheres, cubes=slots, arrows=arrows))
    col = {int(d): j for j, d in enumerate(r.ids)}
    points = []
    for a, b in r.edges:
        ja, jb = col.get(int(a)), col.get(int(b))
        if ja is None or jb is None or not (r.alive[k, ja] and r.alive[k, jb]):
            continue
        points += [m.Point3(x=float(pos[ja, 0]), y=float(pos[ja, 1]), z=float(pos[ja, 2])),
                   m.Point3(x=float(pos[jb, 0]), y=float(pos[jb, 1]), z=float(pos[jb, 2]))]
    entities.append(m.SceneEntity(timestamp=stamp, frame_id="world", id="edges", lines=[
        m.LinePrimitive(type=m.LinePrimitiveLineType.LineList, thickness=0.02,
                        points=points, color=color((0.8, 0.8, 0.8, 0.8)))]))
    return m.SceneUpdate(entities=entities)


def _towards(d: np.ndarray) -> tuple[float, float, float, float]:
    """The quaternion (w, x, y, z) that turns +x onto the unit vector ``d``: about
    ``x cross d = (0, -dz, dy)`` by the angle between them (half-angle form)."""
    dx, dy, dz = (float(v) for v in d)
    w = 1.0 + dx
    if w < 1e-9:
        return (0.0, 0.0, 0.0, 1.0)  # (d = -x: half a turn about z)
    norm = math.sqrt(w * w + dy * dy + dz * dz)
    return (w / norm, 0.0, -dz / norm, dy / norm)


# ----------------------------------------------------------------------------- ROS 2
ROS2_TYPES = ("geometry_msgs/msg/PoseStamped", "nav_msgs/msg/Odometry", "tf2_msgs/msg/TFMessage")


def body_twist(state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """States' velocities and angular velocities in their body frames, as
    ``nav_msgs/Odometry`` gives them (in ``child_frame_id``): ``R^T v`` with ``R = Rz(psi)
    Ry(theta) Rx(phi)``, and the body rates of the ZYX Euler rates. ``state (..., 12)``;
    returns two ``(..., 3)``."""
    th, ph, ps = state[..., 6], state[..., 7], state[..., 8]
    dth, dph, dps = state[..., 9], state[..., 10], state[..., 11]
    ct, st, cf, sf, cp, sp = np.cos(th), np.sin(th), np.cos(ph), np.sin(ph), np.cos(ps), np.sin(ps)
    rot = np.stack([np.stack([cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf], -1),
                    np.stack([sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf], -1),
                    np.stack([-st, ct * sf, ct * cf], -1)], -2)  # (..., 3, 3)
    rates = np.stack([dph - dps * st, dth * cf + dps * ct * sf, -dth * sf + dps * ct * cf], -1)
    return np.einsum("...ji,...j->...i", rot, state[..., 3:6]), rates


def _write_ros2(runs: list[RunSeries], tmp: Path, epoch: int) -> dict[str, int]:
    try:
        from mcap.writer import Writer
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise ExportError(f"swarm export --mcap --ros2 needs mcap and rosbags: "
                          f"{FOXGLOVE_EXTRA}") from None
    store = get_typestore(Stores.ROS2_HUMBLE)  # (the types and definitions ROS 2 ships)
    ty = store.types
    time_t, header_t = ty["builtin_interfaces/msg/Time"], ty["std_msgs/msg/Header"]
    point_t, quat_t, vec_t = (ty["geometry_msgs/msg/Point"], ty["geometry_msgs/msg/Quaternion"],
                              ty["geometry_msgs/msg/Vector3"])
    pose_t, posed_t = ty["geometry_msgs/msg/Pose"], ty["geometry_msgs/msg/PoseStamped"]
    odom_t, tf_t = ty["nav_msgs/msg/Odometry"], ty["tf2_msgs/msg/TFMessage"]
    zeros = np.zeros(36)
    counts: dict[str, int] = {}
    with tmp.open("wb") as f:
        writer = Writer(f)
        writer.start(profile="ros2", library="ladrc-swarm (rosbags CDR)")
        schemas = {name: writer.register_schema(
            name=name, encoding="ros2msg",
            data=store.generate_msgdef(name, ros_version=2)[0].encode()) for name in ROS2_TYPES}
        channels: dict[str, int] = {}

        def put(topic: str, name: str, msg: Any, stamp: int) -> None:
            if topic not in channels:
                channels[topic] = writer.register_channel(topic=topic, message_encoding="cdr",
                                                          schema_id=schemas[name])
            writer.add_message(channel_id=channels[topic], log_time=stamp, publish_time=stamp,
                               data=bytes(store.serialize_cdr(msg, name)))
            counts[topic] = counts.get(topic, 0) + 1

        for r in runs:
            p = r.prefix
            names = [f"drone_{int(d)}" for d in r.ids]
            # (plain lists: indexing them costs a fraction of numpy's scalars)
            pos, q, alive = r.state[:, :, 0:3].tolist(), r.quat.tolist(), r.alive.tolist()
            vb, om = (a.tolist() for a in body_twist(r.state))
            for k, t in enumerate(r.t.tolist()):
                stamp = _stamp(epoch, t)
                header = header_t(stamp=time_t(sec=stamp // NS, nanosec=stamp % NS),
                                  frame_id="world")
                transforms = []
                for j, nm in enumerate(names):
                    if not alive[k][j]:
                        continue
                    x, y, z = pos[k][j]
                    w, qx, qy, qz = q[k][j]
                    quat = quat_t(x=qx, y=qy, z=qz, w=w)
                    pose = pose_t(position=point_t(x=x, y=y, z=z), orientation=quat)
                    put(f"{p}/{nm}/pose", ROS2_TYPES[0], posed_t(header=header, pose=pose), stamp)
                    (vx, vy, vz), (wx, wy, wz) = vb[k][j], om[k][j]
                    twist = ty["geometry_msgs/msg/Twist"](linear=vec_t(x=vx, y=vy, z=vz),
                                                          angular=vec_t(x=wx, y=wy, z=wz))
                    put(f"{p}/{nm}/odom", ROS2_TYPES[1], odom_t(
                        header=header, child_frame_id=nm,
                        pose=ty["geometry_msgs/msg/PoseWithCovariance"](pose=pose,
                                                                        covariance=zeros),
                        twist=ty["geometry_msgs/msg/TwistWithCovariance"](twist=twist,
                                                                          covariance=zeros)),
                        stamp)
                    transforms.append(ty["geometry_msgs/msg/TransformStamped"](
                        header=header, child_frame_id=nm,
                        transform=ty["geometry_msgs/msg/Transform"](
                            translation=vec_t(x=x, y=y, z=z), rotation=quat)))
                put(f"{p}/tf", ROS2_TYPES[2], tf_t(transforms=transforms), stamp)
        writer.finish()
    return counts
