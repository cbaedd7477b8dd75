"""The scene of one swarm: what is drawn and how a frame poses it.

Each drone a small X quadrotor (:func:`web.geometry.quadrotor_mesh`), one colour per
drone, posed from its state with ``R = Rz(psi) Ry(theta) Rx(phi)``; formation edges;
each follower's reference as a translucent, level copy of the drone (a ghost) with a
thin line to it; trails of the last ``trail_s``; the leader's path; wind arrows at the
drones; a coarse grid of wind arrows around the swarm (the true field when the source
has one, else an inverse-distance interpolation of the winds logged at the drones). Dead
drones turn grey, their label says "lost", and their formation edges fade. Labels are
sized in the scene, in proportion to the nearest-neighbour distance
(:func:`web.geometry.label_layout`), so they do not overlap at any zoom. They hang from
one frame at the swarm's centre: a formation that flies moves that frame alone, and a
label is sent again only when its drone has moved within the formation by
``LABEL_TOLERANCE`` of its height (twelve labels sent five times a second were a third
of a live view's messages).

Load: a layer's drones and ghosts are one batched mesh and its lines one node, so a
pose update is two messages (three with the wind arrows) for any number of drones.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import viser
from viser import _messages as viser_messages  # (assign_arrays: one update message)

from web.geometry import (
    label_layout,
    padded,
    polyline_segments,
    quadrotor_mesh,
    quat_wxyz_from_euler,
    wind_grid,
)
from web.model import Frame, History, Source

__all__ = [
    "COMPARE_COLORS",
    "DEAD_COLOR",
    "EDGE_COLOR",
    "EDGE_DEAD_COLOR",
    "PALETTE",
    "SwarmLayer",
    "ViewConfig",
    "assign_array",
    "assign_arrays",
    "css_color",
    "drone_color",
]

PALETTE: tuple[tuple[int, int, int], ...] = (
    (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
    (140, 86, 75), (227, 119, 194), (188, 189, 34), (23, 190, 207), (127, 127, 127),
)
"""Drone colours (matplotlib's tab10), by drone index across all shown swarms."""

COMPARE_COLORS: tuple[tuple[int, int, int], ...] = PALETTE[:4]
"""Compare mode: one hue per controller, in ``COMPARE_CONTROLLERS`` order; its drones get
lighter and darker shades of it."""

DEAD_COLOR = (150, 150, 150)
"""The colour of a drone that is no longer alive."""

WIND_COLOR = (30, 90, 220)  # arrows at the drones
WIND_GRID_COLOR = (120, 170, 235)  # arrows of the grid around the swarm
GHOST_OPACITY = 0.3  # of a follower's ghost at its reference
EDGE_COLOR = (70, 70, 70)
EDGE_DEAD_COLOR = (205, 205, 205)  # an edge with a dead end

_SHADES = (0.0, 0.45, -0.35, 0.25, -0.2, 0.6, -0.5, 0.15)  # + towards white, - black


def drone_color(base: tuple[int, int, int], alive: bool) -> tuple[int, int, int]:
    """The colour to draw a drone with: its own while alive, :data:`DEAD_COLOR` after."""
    return tuple(base) if alive else DEAD_COLOR  # type: ignore[return-value]


def _shade(base: tuple[int, int, int], i: int) -> tuple[int, int, int]:
    f = _SHADES[i % len(_SHADES)]
    target = 255.0 if f > 0 else 0.0
    return tuple(round(c + abs(f) * (target - c)) for c in base)  # type: ignore[return-value]


def css_color(c: tuple[int, int, int]) -> str:
    """``#rrggbb``."""
    return "#{:02x}{:02x}{:02x}".format(*c)


@dataclass(frozen=True)
class ViewConfig:
    """Rates, windows and sizes of the view."""

    pose_hz: float = 30.0  # pose update rate [Hz]
    chart_hz: float = 5.0  # chart, trail and text update rate [Hz]
    chart_window_s: float = 20.0  # chart window [s]
    chart_points: int = 200  # samples per chart series
    trail_s: float = 10.0  # trail length [s]
    trail_points: int = 100  # samples per trail
    path_points: int = 300  # samples of the leader's path
    drone_size: float = 1.6  # drawing scale, exaggerated to be seen (1: 0.5 m rotor diagonal)
    wind_scale: float = 0.35  # wind arrow length per air speed [m per m/s]
    wind_grid_n: int = 4  # wind grid points per side
    side_by_side_gap: float = 2.0  # extra spacing between compared swarms [m]
    min_view_span: float = 4.0  # the camera frames at least this wide an area [m]
    view_margin: float = 1.5  # framed width per width of the swarm's drawing
    follow_tau_s: float = 0.3  # time constant of the camera following the swarm [s]
    text_every: int = 5  # status texts every this many chart updates (time: every one)

    def __post_init__(self) -> None:
        if self.text_every < 1:
            raise ValueError(f"text_every must be >= 1, got {self.text_every}")
        if self.pose_hz <= 0 or self.chart_hz <= 0:
            raise ValueError(f"rates must be > 0, got {self.pose_hz}, {self.chart_hz}")
        if self.chart_points < 2 or self.trail_points < 2:
            raise ValueError("chart_points and trail_points must be >= 2")


def assign_array(handle: Any, name: str, value: np.ndarray) -> None:
    """``handle.<name> = value`` for a fresh array the caller will not touch again
    (:func:`assign_arrays` of one)."""
    assign_arrays(handle, {name: value})


def assign_arrays(handle: Any, values: dict[str, np.ndarray]) -> None:
    """``handle.<name> = value`` for each of ``values``, fresh arrays that the caller
    will not touch again, in one message.

    viser's generic setter casts by type hint, compares with the stored value and copies
    twice: about a fifth of the server's CPU at 30 Hz (``bench/web.py``), and each
    property is a message of its own. When every stored array has the same dtype and
    shape, this copies into them (the state later clients get) and queues one update of
    them all (viser's update message is a mapping of properties; a drone batch's
    positions and orientations together save 30 messages a second); otherwise, or if
    viser's internals have moved, it falls back to the setter.
    """
    impl: Any = getattr(handle, "_impl", None)
    props, api = getattr(impl, "props", None), getattr(impl, "api", None)
    update = getattr(viser_messages, "SceneNodeUpdateMessage", None)
    current: dict[str, Any] = {name: getattr(props, name, None) for name in values}
    if (update is None or api is None or getattr(impl, "removed", True)
            or not all(isinstance(c, np.ndarray) and c.dtype == v.dtype and c.shape == v.shape
                       for c, v in zip(current.values(), values.values(), strict=True))):
        for name, value in values.items():
            setattr(handle, name, value)
        return
    for name, value in values.items():
        current[name][...] = value
    api._queue_scene_message(update(impl.name, dict(values)))


def assign_plot_data(handle: Any, series: Sequence[np.ndarray]) -> None:
    """``handle.data = series`` for a uPlot chart: the x axis and each series, as
    float64 arrays.

    viser's generic setter casts a tuple element by element by its type hint, building
    typing aliases each time: most of a chart update's CPU, at 5 Hz for four charts.
    This stores and queues what it would (fresh contiguous float64 arrays, which the
    caller will not touch again); it falls back to the setter if viser's internals have
    moved.
    """
    data = tuple(np.ascontiguousarray(a, dtype=np.float64) for a in series)
    impl: Any = getattr(handle, "_impl", None)
    queue = getattr(handle, "_queue_update", None)
    props: Any = getattr(impl, "props", None)
    if queue is None or getattr(impl, "removed", True) or not hasattr(props, "data"):
        handle.data = data
        return
    props.data = data
    queue("data", data)


LABEL_TOLERANCE = 0.25
"""A label is sent again once its place within the formation is this many label heights
off the one it has (the frame they hang from follows the swarm at every update)."""


class SwarmLayer:
    """One swarm in the scene (one per controller in compare mode), under its own root
    frame.

    The drones of a layer and their ghosts are one batched mesh; formation edges and
    reference lines share one line-segment node, trails and the leader's path another.
    A pose update is then two messages (:func:`assign_arrays`) for any number of drones.

    Args:
        hue: compare mode: the layer's colour (its drones get shades of it) and
            ``name`` is shown above the swarm; None: one palette colour per drone from
            ``color_offset``.
    """

    def __init__(self, server: viser.ViserServer, index: int, source: Source, name: str,
                 color_offset: int, cfg: ViewConfig,
                 hue: tuple[int, int, int] | None = None) -> None:
        self.server = server
        self.source = source
        self.name = name
        self.cfg = cfg
        self.color_offset = color_offset
        self.hue = hue
        self.root = f"/swarm{index}"
        self.root_frame = server.scene.add_frame(self.root, show_axes=False)
        # on_drone_click(client_id, drone_id): a browser clicked a drone (the cockpit)
        self.on_drone_click: Any = None
        self.name_label: Any = None
        if hue is not None:
            self.name_label = server.scene.add_label(
                f"{self.root}/name", name, font_size_mode="scene",
                font_scene_height=0.3, anchor="bottom-center")
        self.stack = 0  # overlaid compare: this layer's name goes this many lines up
        self.show_drone_labels = True
        self._label_height: float | None = None
        self.ids: tuple[int, ...] = ()
        self.status: tuple[object, ...] = ()
        self.drones: Any = None
        self.labels: dict[int, Any] = {}
        self.label_frame: Any = None  # the labels hang from it, at the swarm's centre
        self._label_at: dict[int, np.ndarray] = {}  # each label's place in it, as sent
        self.lines: Any = None
        self.edge_pairs: list[tuple[int, int]] = []
        self._n_edges = 0
        self._edge_a = self._edge_b = np.zeros(0, dtype=int)
        self.paths: Any = None
        self.path_leader: int | None = None
        self.wind_handle: Any = None
        self.wind_shown = False
        self.grid_handle: Any = None
        self.trails_visible = True

    def color_of(self, i: int) -> tuple[int, int, int]:
        if self.hue is not None:
            return _shade(self.hue, i)
        return PALETTE[(self.color_offset + i) % len(PALETTE)]

    @property
    def offset(self) -> np.ndarray:
        """(3,) where the layer's root frame sits [m] (compare: side by side)."""
        return np.asarray(self.root_frame.position, dtype=np.float64)

    def _clicked(self, event: Any) -> None:
        """A click on a drone (or its ghost): who clicked which drone, to the hook."""
        k = getattr(event, "instance_index", None)
        if self.on_drone_click is not None and k is not None and self.ids:
            self.on_drone_click(event.client_id, self.ids[int(k) % len(self.ids)])

    def colors(self, alive: Sequence[bool]) -> np.ndarray:
        """(N, 3) uint8: each drone's colour, grey where dead."""
        return np.array([drone_color(self.color_of(i), bool(a)) for i, a in enumerate(alive)],
                        dtype=np.uint8).reshape(-1, 3)

    def ensure_drones(self, ids: Sequence[int] | np.ndarray) -> bool:
        """(Re)build the per-drone nodes if the drone set changed; True if it did."""
        ids = tuple(np.asarray(ids, dtype=np.int64).tolist())
        if ids == self.ids:
            return False
        sc = self.server.scene
        for h in (self.drones, self.lines, self.paths, self.wind_handle,
                  *self.labels.values(), self.label_frame):
            if h is not None:
                h.remove()
        self.ids, self.labels, self.status, self.path_leader = ids, {}, (), None
        self._label_height, self._label_at, self.label_frame = None, {}, None
        self.drones = self.lines = self.paths = self.wind_handle = None
        n = len(ids)
        if n == 0:
            return True
        alive = (True,) * n
        zeros, unit = np.zeros((n, 3)), np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
        verts, faces = quadrotor_mesh(self.cfg.drone_size)
        # instances 0..n-1 are the drones, n..2n-1 their ghosts (at the references)
        self.drones = sc.add_batched_meshes_simple(
            f"{self.root}/drones", verts, faces, np.concatenate([unit, unit]),
            np.concatenate([zeros, zeros]), batched_colors=np.tile(self.colors(alive), (2, 1)),
            batched_opacities=np.repeat([1.0, GHOST_OPACITY], n).astype(np.float32),
            lod="off", flat_shading=True)
        self.drones.on_click(self._clicked)
        self.label_frame = sc.add_frame(f"{self.root}/labels", show_axes=False)
        for d in ids:  # sized in the scene: see update_labels
            self.labels[d] = sc.add_label(f"{self.root}/labels/label_{d}", f"d{d}",
                                          font_size_mode="scene", font_scene_height=0.1,
                                          anchor="bottom-center",
                                          visible=self.show_drone_labels)
        self.edge_pairs = [(a, b) for a, b in self.source.edges if a in ids and b in ids]
        self._n_edges = len(self.edge_pairs)
        self._edge_a = np.array([ids.index(a) for a, _ in self.edge_pairs], dtype=int)
        self._edge_b = np.array([ids.index(b) for _, b in self.edge_pairs], dtype=int)
        m = len(self.edge_pairs) + n
        self.lines = sc.add_line_segments(f"{self.root}/lines", np.zeros((m, 2, 3)),
                                          EDGE_COLOR, thickness=0.018)
        k = (self.cfg.trail_points - 1) * n + self.cfg.path_points - 1
        self.paths = sc.add_line_segments(f"{self.root}/paths", np.zeros((k, 2, 3)),
                                          EDGE_COLOR, thickness=0.015,
                                          visible=self.trails_visible)
        self.wind_handle = sc.add_arrows(
            f"{self.root}/wind_at_drones", np.zeros((n, 2, 3)), WIND_COLOR,
            shaft_radius=0.03, head_radius=0.08, head_length=0.15, visible=False)
        self.wind_shown = False
        return True

    def _recolor(self, frame: Frame) -> None:
        alive = tuple(bool(a) for a in frame.alive)
        cols = self.colors(alive)
        self.drones.batched_colors = np.tile(cols, (2, 1))
        # the leader has no ghost (its reference is its own path): scaled to nothing
        self.drones.batched_scales = np.concatenate(
            [np.ones(len(cols)), frame.follower_mask]).astype(np.float32)
        for d, a in zip(self.ids, alive, strict=True):
            text = (f"d{d}" + (" leader" if d == frame.leader else "")
                    + ("" if a else " lost"))
            self.labels[d].text = text
        index = {d: i for i, d in enumerate(self.ids)}
        ends_a = np.array([index[p] for p, _ in self.edge_pairs], dtype=int)
        ends_b = np.array([index[q] for _, q in self.edge_pairs], dtype=int)
        edge_ok = frame.alive[ends_a] & frame.alive[ends_b]
        edge_cols = np.where(edge_ok[:, None], EDGE_COLOR, EDGE_DEAD_COLOR).reshape(-1, 3)
        seg_cols = np.concatenate([edge_cols, cols]).astype(np.uint8)
        self.lines.colors = np.repeat(seg_cols[:, None, :], 2, axis=1)
        k = self.cfg.trail_points - 1
        lead = self.ids.index(frame.leader) if frame.leader in self.ids else 0
        dark = np.array([int(c * 0.55) for c in self.color_of(lead)], dtype=np.uint8)
        path_cols = np.concatenate([np.repeat(cols, k, axis=0),
                                    np.tile(dark, (self.cfg.path_points - 1, 1))])
        self.paths.colors = np.repeat(path_cols[:, None, :], 2, axis=1)

    def update_poses(self, frame: Frame, show_wind: bool) -> None:
        """Drone poses, ghosts, edges, reference lines and wind arrows (30 Hz)."""
        if not self.ids or len(frame.drone_ids) != len(self.ids):
            return
        status = (tuple(frame.alive.tolist()), frame.leader)
        if status != self.status:
            self._recolor(frame)
            self.status = status
        n = len(self.ids)
        pos = frame.positions
        ref = np.where(frame.follower_mask[:, None], frame.reference, pos)
        # one buffer per message: drones then ghosts; ghosts level, with the drone's yaw
        xyz = np.empty((2 * n, 3), dtype=np.float32)
        xyz[:n], xyz[n:] = pos, ref
        angles = np.zeros((3, 2 * n))
        angles[:, :n] = frame.state[:, 6:9].T
        angles[2, n:] = frame.state[:, 8]
        assign_arrays(self.drones, {"batched_positions": xyz, "batched_wxyzs":
                                    quat_wxyz_from_euler(*angles).astype(np.float32)})
        lines = np.empty((self._n_edges + n, 2, 3), dtype=np.float32)
        lines[: self._n_edges, 0] = pos[self._edge_a]
        lines[: self._n_edges, 1] = pos[self._edge_b]
        lines[self._n_edges :, 0], lines[self._n_edges :, 1] = pos, ref
        assign_array(self.lines, "points", lines)
        if show_wind != self.wind_shown:
            self.wind_handle.visible = self.wind_shown = show_wind
        if show_wind:
            tip = pos + self.cfg.wind_scale * frame.wind
            assign_array(self.wind_handle, "points",
                         np.stack([pos, tip], axis=1).astype(np.float32))

    def label_position(self, drone_id: int) -> np.ndarray:
        """(3,) where drone ``drone_id``'s label is, in the layer's frame [m]."""
        return (np.asarray(self.label_frame.position, dtype=np.float64)
                + np.asarray(self.labels[drone_id].position, dtype=np.float64))

    def update_labels(self, frame: Frame) -> None:
        """Label positions and sizes (at ``chart_hz``): each drone's label above it, its
        text height and lift fractions of the nearest-neighbour distance
        (:func:`label_layout`); compare mode: the layer's name above the swarm."""
        if tuple(int(d) for d in frame.drone_ids) != self.ids:
            return
        pos = frame.positions
        height, lift = label_layout(pos, self.cfg.drone_size)
        # resend the size only when it has changed noticeably
        resize = (self._label_height is None
                  or abs(height - self._label_height) > 0.1 * self._label_height)
        if resize or self._label_height is None:
            self._label_height = height
        shown_height = self._label_height
        known = np.isfinite(pos).all(axis=1)  # (a lost drone of a swarm run has none)
        if known.any():
            centre = pos[known].mean(axis=0)
            self.label_frame.position = centre
        tolerance = LABEL_TOLERANCE * shown_height
        for i, d in enumerate(self.ids):
            label = self.labels[d]
            if label.visible != self.show_drone_labels:
                label.visible = self.show_drone_labels
            if resize:
                label.font_scene_height = height
            if known[i]:
                at = pos[i] + np.array([0.0, 0.0, lift]) - centre
                sent = self._label_at.get(d)
                if resize or sent is None or np.abs(at - sent).max() > tolerance:
                    label.position = at
                    self._label_at[d] = at
        if self.name_label is not None:
            pts = frame.alive_positions
            if len(pts):
                name_h = 1.4 * height if self._label_height is None else 1.4 * self._label_height
                top = float(pts[:, 2].max()) + lift + 2.0 * height + self.stack * 1.4 * name_h
                self.name_label.position = (*pts[:, :2].mean(axis=0), top)
                if resize:
                    self.name_label.font_scene_height = name_h

    def update_trails(self, hist: History, frame: Frame) -> None:
        """Trails of the last ``trail_s`` and the leader's path (at ``chart_hz``)."""
        if self.paths is None or hist.positions.shape[1] != len(self.ids) or not len(hist.t):
            return
        k = self.cfg.trail_points
        segs = [polyline_segments(padded(hist.positions[:, i], k))
                for i in range(len(self.ids))]
        path_fn = getattr(self.source, "path", None)
        path = (np.asarray(path_fn(frame.leader, frame.t, self.cfg.path_points))
                if path_fn is not None else np.zeros((0, 3)))
        segs.append(polyline_segments(padded(path, self.cfg.path_points)))
        assign_array(self.paths, "points", np.concatenate(segs).astype(np.float32))

    def update_wind_grid(self, frame: Frame, visible: bool) -> None:
        """The coarse wind grid around the swarm (at half ``chart_hz``)."""
        src_field = self.source.wind_field
        if not visible or (src_field is None and not self.source.has_wind):
            if self.grid_handle is not None:
                self.grid_handle.visible = False
            return
        pos = frame.positions[frame.alive] if frame.alive.any() else frame.positions
        lo, hi = pos[:, :2].min(axis=0) - 2.0, pos[:, :2].max(axis=0) + 2.0
        n = self.cfg.wind_grid_n
        gx, gy = np.meshgrid(np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n))
        pts = np.column_stack([gx.ravel(), gy.ravel(), np.full(n * n, pos[:, 2].mean())])
        if src_field is not None:
            vel = np.asarray(src_field.velocity(frame.t, pts), dtype=float)
        else:
            vel = wind_grid(frame.positions, frame.wind, pts)
        seg = np.stack([pts, pts + self.cfg.wind_scale * vel], axis=1).astype(np.float32)
        if self.grid_handle is None:
            self.grid_handle = self.server.scene.add_arrows(
                f"{self.root}/wind_grid", seg, WIND_GRID_COLOR, shaft_radius=0.02,
                head_radius=0.06, head_length=0.12)
        else:
            assign_array(self.grid_handle, "points", seg)
            self.grid_handle.visible = True
