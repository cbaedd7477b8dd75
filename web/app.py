"""The browser view of a swarm: a viser scene and panel fed by a replay or live source.

Scene (z up, metres; the frame of the run directory): each drone a small X quadrotor
(body, arms, four rotor discs, a wedge on top pointing along body +x for the heading),
one colour per drone, posed from its state with ``R = Rz(psi) Ry(theta) Rx(phi)``;
formation edges; each follower's reference as a translucent, level copy of the drone
(a ghost) with a thin line to it; trails of the last ``trail_s``; the leader's path;
wind arrows at the drones; a coarse grid of wind arrows around the swarm (the true
field when the source has one, else an inverse-distance interpolation of the winds
logged at the drones, and the panel says which); a ground grid that moves with the
swarm. Dead drones turn grey, their label says "lost", and their formation edges fade.
Labels are sized in the scene, in proportion to the nearest-neighbour distance
(:func:`label_layout`), so they do not overlap at any zoom.

Camera: it frames the swarm as it is now (its extent plus a margin, not the whole path)
and, while "Follow swarm" is on, follows the centroid of the alive drones at
``chart_hz``: each connected client's camera is translated so that it looks at the
(smoothed) centroid, keeping that client's viewing direction and distance. viser
reports a user's drag and the echo of our own update alike, so a user who wants to pan
away turns following off.

Panel: time, real-time factor, controller, message counters, drones alive, last event;
replay controls (play/pause, speed 0.25x..8x, seek slider, loop); compare layout
(side by side in a grid, or overlaid); the error measure (formation error, the default,
or tracking error ``|p - r|``: :mod:`web.sources`); uPlot charts: that error per drone
with the swarm RMS (compare: a second chart with one RMS curve per controller), altitude
per drone, rotor speeds of one drone or min/max over all.

Load (``bench/web.py``): each layer's drones and ghosts are one batched mesh and its
lines one node, so a pose update is three messages (four with the wind arrows) in one
``server.atomic()`` batch, at ``pose_hz``; the error chart, trails, labels, camera and
time at ``chart_hz``; altitude and rotor charts and the wind grid at half that,
alternately; the other texts every ``text_every`` chart updates. Charts show a rolling
window. Nothing but the camera is sent while a replay is paused or the bus is silent.
"""
from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import threading
import time
import warnings
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import viser
import viser.uplot

from swarm.compare import CONTROLLERS
from swarm.scenario import Scenario
from web.sources import (
    COMPARE_CONTROLLERS,
    FORMATION,
    TRACKING,
    CompareSource,
    Frame,
    History,
    LiveSource,
    ReplaySource,
    Source,
    load_source,
    quat_wxyz_from_euler,
)

__all__ = [
    "COMPARE_COLORS",
    "DEAD_COLOR",
    "ERROR_CHOICES",
    "PALETTE",
    "SPEEDS",
    "PlaybackClock",
    "SwarmView",
    "ViewConfig",
    "drone_color",
    "label_layout",
    "live_main",
    "live_on_bus",
    "live_source",
    "replay_main",
    "scenario_settings",
    "serve",
    "wind_grid",
]

log = logging.getLogger(__name__)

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

SPEEDS = ("0.25x", "0.5x", "1x", "2x", "4x", "8x")
"""Replay speed choices."""

WIND_COLOR = (30, 90, 220)  # arrows at the drones
WIND_GRID_COLOR = (120, 170, 235)  # arrows of the grid around the swarm
GHOST_OPACITY = 0.3  # of a follower's ghost at its reference
EDGE_COLOR = (70, 70, 70)
EDGE_DEAD_COLOR = (205, 205, 205)  # an edge with a dead end

ROTOR_ALL = "all drones: min/max"

ERROR_CHOICES = {FORMATION: "formation error", TRACKING: "tracking error ‖p − r‖"}
"""The error measures the charts can show (:mod:`web.sources`), by key, as the dropdown
names them."""

VIEW_DIRECTION = np.array([-0.5, -0.75, 0.5]) / np.linalg.norm([-0.5, -0.75, 0.5])
"""From the look-at point towards the camera, at first (above, behind and to the left)."""

LABEL_HEIGHT = 0.15  # label text height per nearest-neighbour distance
LABEL_LIFT = 0.3  # label height above its drone per nearest-neighbour distance
_SHADES = (0.0, 0.45, -0.35, 0.25, -0.2, 0.6, -0.5, 0.15)  # + towards white, - black


def drone_color(base: tuple[int, int, int], alive: bool) -> tuple[int, int, int]:
    """The colour to draw a drone with: its own while alive, :data:`DEAD_COLOR` after."""
    return tuple(base) if alive else DEAD_COLOR  # type: ignore[return-value]


def label_layout(positions: np.ndarray, drone_size: float) -> tuple[float, float]:
    """Text height and lift of the drone labels, in scene metres: fractions of the
    nearest-neighbour distance, so the labels of neighbours stay apart at any zoom.

    Args:
        positions: (N, 3) drone positions [m] (non-finite rows are ignored).
        drone_size: the drawing scale (:attr:`ViewConfig.drone_size`), for a lone drone.

    Returns:
        ``(height, lift)`` [m]: the text height (0.04 m at least, at most 0.15 of the
        drawing scale) and the label's height above its drone.
    """
    pts = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(axis=1)]
    if len(pts) >= 2:
        d = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
        np.fill_diagonal(d, np.inf)
        spacing = float(d.min(axis=1).min())
    else:
        spacing = 2.0 * drone_size
    height = min(max(LABEL_HEIGHT * spacing, 0.04), 0.15 * drone_size)
    lift = max(LABEL_LIFT * spacing, 0.08 * drone_size)
    return height, lift


def _shade(base: tuple[int, int, int], i: int) -> tuple[int, int, int]:
    f = _SHADES[i % len(_SHADES)]
    target = 255.0 if f > 0 else 0.0
    return tuple(round(c + abs(f) * (target - c)) for c in base)  # type: ignore[return-value]


def wind_grid(positions: np.ndarray, winds: np.ndarray, points: np.ndarray,
              power: float = 2.0) -> np.ndarray:
    """Inverse-distance-weighted interpolation of the winds measured at the drones.

    This is what the view's wind grid shows when the true field is not available: an
    interpolation of the drones' own samples, not the field.

    Args:
        positions: (N, 3) drone positions [m].
        winds: (N, 3) air velocity at the drones [m/s].
        points: (M, 3) where to interpolate [m].
        power: the distance exponent.

    Returns:
        (M, 3) air velocity [m/s].
    """
    d = np.linalg.norm(points[:, None, :] - positions[None, :, :], axis=-1)  # (M, N)
    w = 1.0 / np.maximum(d, 1e-6) ** power
    return (w @ winds) / w.sum(axis=1, keepdims=True)


class PlaybackClock:
    """Replay time: play, pause, speed, seek and loop, against a wall clock.

    Args:
        t_start: first time [s].
        t_end: last time [s].
        speed: replay speed (sim seconds per wall second).
        playing: start playing.
        loop: wrap to ``t_start`` at the end (else pause there).
        wall: wall clock [s] (for tests).
    """

    def __init__(self, t_start: float, t_end: float, *, speed: float = 1.0,
                 playing: bool = True, loop: bool = True,
                 wall: Callable[[], float] = time.monotonic) -> None:
        if t_end < t_start:
            raise ValueError(f"t_end {t_end} < t_start {t_start}")
        if speed <= 0:
            raise ValueError(f"speed must be > 0, got {speed}")
        self.t_start, self.t_end = float(t_start), float(t_end)
        self.loop = loop
        self._wall = wall
        self._speed = float(speed)
        self._playing = playing
        self._t0 = self.t_start
        self._w0 = wall()

    @property
    def speed(self) -> float:
        return self._speed

    @property
    def playing(self) -> bool:
        self._settle()
        return self._playing

    @property
    def t(self) -> float:
        """Current replay time [s]."""
        return self._settle()

    def _settle(self) -> float:
        if not self._playing:
            return self._t0
        t = self._t0 + (self._wall() - self._w0) * self._speed
        span = self.t_end - self.t_start
        if t > self.t_end:
            if self.loop and span > 0:
                t = self.t_start + (t - self.t_start) % span
                self._t0, self._w0 = t, self._wall()
            else:
                self._t0, self._playing = self.t_end, False
                t = self.t_end
        return t

    def play(self) -> None:
        t = self._settle()
        if t >= self.t_end and not self.loop:
            t = self.t_start
        self._t0, self._w0, self._playing = t, self._wall(), True

    def pause(self) -> None:
        self._t0, self._playing = self._settle(), False

    def seek(self, t: float) -> None:
        self._settle()
        self._t0 = min(max(float(t), self.t_start), self.t_end)
        self._w0 = self._wall()

    def set_speed(self, speed: float) -> None:
        if speed <= 0:
            raise ValueError(f"speed must be > 0, got {speed}")
        self._t0, self._w0 = self._settle(), self._wall()
        self._speed = float(speed)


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
    """``handle.<name> = value`` for a fresh array that the caller will not touch again.

    viser's generic setter casts by type hint, compares with the stored value and copies
    twice: about a fifth of the server's CPU at 30 Hz (``bench/web.py``). When the stored array
    has the same dtype and shape, this copies into it (the state later clients get) and
    queues ``value`` itself; otherwise, or if viser's internals have moved, it falls back
    to the setter.
    """
    impl = getattr(handle, "_impl", None)
    current = getattr(getattr(impl, "props", None), name, None)
    queue = getattr(handle, "_queue_update", None)
    if (not isinstance(current, np.ndarray) or current.dtype != value.dtype
            or current.shape != value.shape or getattr(impl, "removed", True) or queue is None):
        setattr(handle, name, value)
        return
    current[...] = value
    queue(name, value)


def _rz(angle: float) -> tuple[float, float, float, float]:
    return (math.cos(angle / 2), 0.0, 0.0, math.sin(angle / 2))


def _padded(points: np.ndarray, k: int) -> np.ndarray:
    """(k, 3): the last k points, padded at the front by repeating the first."""
    if len(points) == 0:
        return np.zeros((k, 3))
    points = points[-k:]
    if len(points) < k:
        points = np.concatenate([np.repeat(points[:1], k - len(points), axis=0), points])
    return points


def _polyline_segments(points: np.ndarray) -> np.ndarray:
    """(K, 3) polyline -> (K-1, 2, 3) segments."""
    return np.stack([points[:-1], points[1:]], axis=1)


def _orient_outward(vertices: np.ndarray, faces: np.ndarray, centre: np.ndarray
                    ) -> np.ndarray:
    """Flip the triangles of a convex part whose normal points towards its centre."""
    tri = vertices[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    inward = np.einsum("ij,ij->i", normal, tri.mean(axis=1) - centre) < 0
    faces = faces.copy()
    faces[inward] = faces[inward][:, ::-1]
    return faces


def _box(centre: Sequence[float], size: Sequence[float], yaw: float = 0.0
         ) -> tuple[np.ndarray, np.ndarray]:
    """(8, 3) vertices and (12, 3) faces of a box turned by ``yaw`` about z."""
    corners = np.array([[(i & 1) - 0.5, ((i >> 1) & 1) - 0.5, ((i >> 2) & 1) - 0.5]
                        for i in range(8)]) * np.asarray(size)
    c, s = math.cos(yaw), math.sin(yaw)
    corners = corners @ np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]]) + np.asarray(centre)
    quads = [(0, 2, 6, 4), (1, 3, 7, 5), (0, 1, 5, 4), (2, 3, 7, 6), (0, 1, 3, 2), (4, 5, 7, 6)]
    faces = np.array([t for a, b, c_, d in quads for t in ((a, b, c_), (a, c_, d))])
    return corners, _orient_outward(corners, faces, np.asarray(centre, dtype=float))


def _disc(centre: Sequence[float], radius: float, height: float, segments: int = 14
          ) -> tuple[np.ndarray, np.ndarray]:
    """A flat cylinder with its axis along z."""
    ang = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    ring = np.column_stack([radius * np.cos(ang), radius * np.sin(ang), np.zeros(segments)])
    cz = np.asarray(centre, dtype=float)
    half = np.array([0.0, 0.0, height / 2])
    verts = np.concatenate([ring + cz - half, ring + cz + half, [cz - half, cz + half]])
    k = np.arange(segments)
    k1 = (k + 1) % segments
    nb, nt = 2 * segments, 2 * segments + 1
    faces = np.concatenate([
        np.column_stack([k, k1, k1 + segments]), np.column_stack([k, k1 + segments, k + segments]),
        np.column_stack([np.full(segments, nb), k1, k]),
        np.column_stack([np.full(segments, nt), k + segments, k1 + segments]),
    ])
    return verts, _orient_outward(verts, faces, cz)


def _merge(parts: Sequence[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    verts, faces, n = [], [], 0
    for v, f in parts:
        verts.append(v)
        faces.append(f + n)
        n += len(v)
    return (np.concatenate(verts).astype(np.float32),
            np.concatenate(faces).astype(np.uint32))


def _prism(outline: np.ndarray, z0: float, z1: float) -> tuple[np.ndarray, np.ndarray]:
    """A convex polygon (K, 2) extruded from z0 to z1."""
    k = len(outline)
    verts = np.concatenate([np.column_stack([outline, np.full(k, z0)]),
                            np.column_stack([outline, np.full(k, z1)])])
    i = np.arange(k)
    i1 = (i + 1) % k
    caps = [(0, j, j + 1) for j in range(1, k - 1)] + [(k, k + j, k + j + 1)
                                                       for j in range(1, k - 1)]
    faces = np.concatenate([np.column_stack([i, i1, i1 + k]), np.column_stack([i, i1 + k, i + k]),
                            np.array(caps)])
    return verts, _orient_outward(verts, faces, verts.mean(axis=0))


def quadrotor_mesh(size: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """The drone drawing in the body frame (x forward, z up) [m]: a body, the two arms of
    an X, four rotor discs, and a wedge on top pointing along +x (the heading).

    Returns:
        ``vertices (V, 3)`` float32 and ``faces (F, 3)`` uint32.
    """
    s = size
    r = 0.25 * s / math.sqrt(2)  # rotor hub offset along x and y [m]
    wedge = np.array([[0.24, 0.0], [0.0, 0.06], [0.0, -0.06]]) * s
    return _merge([
        _box((0, 0, 0), (0.16 * s, 0.16 * s, 0.06 * s)),
        _box((0, 0, 0), (0.5 * s, 0.025 * s, 0.02 * s), math.pi / 4),
        _box((0, 0, 0), (0.5 * s, 0.025 * s, 0.02 * s), -math.pi / 4),
        _prism(wedge, 0.03 * s, 0.06 * s),
        *(_disc((sx * r, sy * r, 0.025 * s), 0.09 * s, 0.01 * s)
          for sx, sy in ((1, 1), (-1, 1), (-1, -1), (1, -1))),
    ])


class _Layer:
    """One swarm in the scene (one per controller in compare mode), under its own root
    frame.

    The drones of a layer and their ghosts are one batched mesh; formation edges and
    reference lines share one line-segment node, trails and the leader's path another.
    A pose update is then three messages for any number of drones.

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

    def colors(self, alive: Sequence[bool]) -> np.ndarray:
        """(N, 3) uint8: each drone's colour, grey where dead."""
        return np.array([drone_color(self.color_of(i), bool(a)) for i, a in enumerate(alive)],
                        dtype=np.uint8).reshape(-1, 3)

    def ensure_drones(self, ids: Sequence[int]) -> bool:
        """(Re)build the per-drone nodes if the drone set changed; True if it did."""
        ids = tuple(np.asarray(ids, dtype=np.int64).tolist())
        if ids == self.ids:
            return False
        sc = self.server.scene
        for h in (self.drones, self.lines, self.paths, self.wind_handle,
                  *self.labels.values()):
            if h is not None:
                h.remove()
        self.ids, self.labels, self.status, self.path_leader = ids, {}, (), None
        self._label_height = None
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
        for d in ids:  # sized in the scene: see update_labels
            self.labels[d] = sc.add_label(f"{self.root}/label_{d}", f"d{d}",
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
        a = np.array([index[p] for p, _ in self.edge_pairs], dtype=int)
        b = np.array([index[q] for _, q in self.edge_pairs], dtype=int)
        edge_ok = frame.alive[a] & frame.alive[b]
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
        assign_array(self.drones, "batched_positions", xyz)
        assign_array(self.drones, "batched_wxyzs",
                     quat_wxyz_from_euler(*angles).astype(np.float32))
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
        if resize:
            self._label_height = height
        for i, d in enumerate(self.ids):
            label = self.labels[d]
            if label.visible != self.show_drone_labels:
                label.visible = self.show_drone_labels
            if resize:
                label.font_scene_height = height
            if np.isfinite(pos[i]).all():  # a lost drone of a swarm run has no position
                label.position = pos[i] + np.array([0.0, 0.0, lift])
        if self.name_label is not None:
            pts = frame.alive_positions
            if len(pts):
                name_h = 1.4 * self._label_height
                top = float(pts[:, 2].max()) + lift + 2.0 * height + self.stack * 1.4 * name_h
                self.name_label.position = (*pts[:, :2].mean(axis=0), top)
                if resize:
                    self.name_label.font_scene_height = name_h

    def update_trails(self, hist: History, frame: Frame) -> None:
        """Trails of the last ``trail_s`` and the leader's path (at ``chart_hz``)."""
        if self.paths is None or hist.positions.shape[1] != len(self.ids) or not len(hist.t):
            return
        k = self.cfg.trail_points
        segs = [_polyline_segments(_padded(hist.positions[:, i], k))
                for i in range(len(self.ids))]
        path_fn = getattr(self.source, "path", None)
        path = (np.asarray(path_fn(frame.leader, frame.t, self.cfg.path_points))
                if path_fn is not None else np.zeros((0, 3)))
        segs.append(_polyline_segments(_padded(path, self.cfg.path_points)))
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


class SwarmView:
    """A viser scene and panel showing one source (or the runs of a compare).

    Call :meth:`step` to update once, or :meth:`start` for the background loop (as
    :func:`serve` does).

    Args:
        server: the viser server to draw into.
        source: a :class:`~web.sources.ReplaySource`, :class:`~web.sources.LiveSource`
            (or anything with the :class:`~web.sources.Source` interface) or a
            :class:`~web.sources.CompareSource`.
        config: rates, windows and sizes.
        playing: a replay starts playing.
    """

    def __init__(self, server: viser.ViserServer, source: Source | CompareSource,
                 config: ViewConfig | None = None, *, playing: bool = True) -> None:
        self.server = server
        self.cfg = config or ViewConfig()
        self.source = source
        self.compare = isinstance(source, CompareSource)
        sources: list[Source] = source.sources if isinstance(source, CompareSource) else [source]
        self.live = any(s.live for s in sources)
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._started = False
        self._tick = 0
        self._last_key: object = None
        self._rtf_samples: deque[tuple[float, float]] = deque(maxlen=64)
        self._chart_ids: tuple[tuple[int, ...], ...] | None = None
        self._rotor_choice = ROTOR_ALL
        self._rotor_rebuild = False
        self.step_errors = 0
        self._slow_count = 0
        self._half_key: object = None
        self._status: object = None
        self.camera_set = False
        self.camera_target: np.ndarray | None = None  # (3,) the smoothed look-at [m]
        self.camera_radius = 0.0  # the swarm's radius about its centroid [m]
        self._reframe = False  # next follow also sets the distance (the layout changed)
        # formation error by default where a source can compute it, else tracking error
        notes = [s.formation_note for s in sources]
        self.formation_note = next((n for n in notes if n), None)  # why not, for some
        self.formation_known = not all(notes)
        self.metric = FORMATION if self.formation_known else TRACKING

        server.scene.set_up_direction("+z")
        self.ground = server.scene.add_grid("/ground", width=40.0, height=40.0, plane="xy",
                                            cell_size=1.0, section_size=5.0)
        n0 = 0
        self.layers: list[_Layer] = []
        for k, s in enumerate(sources):
            hue = None
            if self.compare:
                idx = (COMPARE_CONTROLLERS.index(s.controller)
                       if s.controller in COMPARE_CONTROLLERS else k)
                hue = COMPARE_COLORS[idx % len(COMPARE_COLORS)]
            name = _long(s.controller) if self.compare else (s.name or s.controller)
            self.layers.append(_Layer(server, k, s, name, n0, self.cfg, hue))
            n0 += max(len(s.drone_ids), 3)

        self.clock: PlaybackClock | None = None
        if not self.live:
            replays: list[ReplaySource] = sources  # type: ignore[assignment]
            self.clock = PlaybackClock(min(r.t_start for r in replays),
                                       max(r.t_end for r in replays), playing=playing)
        self._build_panel()
        for layer in self.layers:
            layer.ensure_drones(layer.source.drone_ids)
        if self.compare:
            self.set_layout(self.dd_layout.value)
        self._set_camera()
        self._rebuild_charts()
        server.on_client_connect(self._on_client_connect)

    # -- panel

    def _build_panel(self) -> None:
        gui = self.server.gui
        self.server.gui.configure_theme(control_width="large")
        title = "live" if self.live else ("compare" if self.compare else "replay")
        gui.add_markdown(f"**ladrc-swarm** ({title})", order=0)
        self.txt_time = gui.add_text("Time [s]", "-", disabled=True, order=1)
        self.txt_rtf = gui.add_text("Real-time factor", "-", disabled=True, order=2)
        ctrl = " vs ".join(layer.source.controller for layer in self.layers)
        self.txt_ctrl = gui.add_text("Controller", ctrl, disabled=True, order=3)
        self.txt_drones = gui.add_text("Drones", "-", disabled=True, order=4)
        self.txt_msgs = gui.add_text("Messages", "-" if self.live else "replay (no messages)",
                                     disabled=True, order=5)
        self.txt_event = gui.add_text("Last event", "-", disabled=True, order=6)
        if self.clock is not None:
            with gui.add_folder("Replay", order=10):
                self.btn_play = gui.add_button("Pause" if self.clock.playing else "Play")
                self.dd_speed = gui.add_dropdown("Speed", SPEEDS, initial_value="1x")
                self.sl_time = gui.add_slider("Time [s]", self.clock.t_start, self.clock.t_end,
                                              0.02, self.clock.t_start)
                self.cb_loop = gui.add_checkbox("Loop", True)
            self.btn_play.on_click(lambda _: self.toggle_play())
            self.dd_speed.on_update(lambda _: self.set_speed(float(self.dd_speed.value[:-1])))
            self.sl_time.on_update(self._on_slider)
            self.cb_loop.on_update(lambda _: setattr(self.clock, "loop", self.cb_loop.value))
        with gui.add_folder("Scene", order=20, expand_by_default=not self.compare):
            if self.compare:
                self.dd_layout = gui.add_dropdown("Layout", ("side by side", "overlaid"),
                                                  initial_value="side by side")
                self.dd_layout.on_update(lambda _: self.set_layout(self.dd_layout.value))
            self.cb_follow = gui.add_checkbox(
                "Follow swarm", True,
                hint="Keep the camera on the swarm (your view direction and zoom stay); "
                     "turn off to pan freely.")
            self.cb_trails = gui.add_checkbox("Trails", True)
            self.cb_wind = gui.add_checkbox("Wind at drones", True)
            self.cb_grid = gui.add_checkbox("Wind grid", True)
            self.cb_trails.on_update(lambda _: self._show_trails(self.cb_trails.value))
            has_field = any(layer.source.wind_field is not None for layer in self.layers)
            has_wind = any(layer.source.has_wind for layer in self.layers)
            if has_field:
                note = "Wind grid: the wind field sampled around the swarm."
            elif has_wind:
                note = ("Wind grid: inverse-distance interpolation of the winds logged "
                        "*at the drones*, not the true field.")
            else:
                note = "No wind data in this stream."
            gui.add_markdown(f"<small>{note} Arrows: {self.cfg.wind_scale} m per m/s.</small>")
        if self.compare:
            labels = [f"{layer.name}: {_palette_note(layer)}" for layer in self.layers]
            gui.add_markdown("<small>" + "<br/>".join(labels) + "</small>", order=25)
        options = (tuple(ERROR_CHOICES.values()) if self.formation_known
                   else (ERROR_CHOICES[TRACKING],))
        self.dd_metric = gui.add_dropdown("Error chart", options,
                                          initial_value=ERROR_CHOICES[self.metric], order=29)
        self.dd_metric.on_update(self._on_metric)
        self.dd_rotor = gui.add_dropdown("Rotor speeds of", (ROTOR_ALL,), initial_value=ROTOR_ALL,
                                         order=30)
        self.dd_rotor.on_update(self._on_rotor_choice)
        self.plot_err: Any = None
        self.plot_rms: Any = None
        self.plot_alt: Any = None
        self.plot_rotor: Any = None
        self._err_note: Any = None

    def _show_trails(self, visible: bool) -> None:
        with self._lock:
            for layer in self.layers:
                layer.trails_visible = visible
                if layer.paths is not None:
                    layer.paths.visible = visible

    def _on_slider(self, event: Any) -> None:
        if event.client is not None and self.clock is not None:  # a user, not our own update
            with self._lock:
                self.clock.seek(self.sl_time.value)

    def _on_rotor_choice(self, _: Any) -> None:
        with self._lock:
            self._rotor_choice = self.dd_rotor.value
            self._rotor_rebuild = True

    def _on_metric(self, _: Any) -> None:
        key = next(k for k, v in ERROR_CHOICES.items() if v == self.dd_metric.value)
        self.set_metric(key)

    def set_metric(self, metric: str) -> None:
        """Which error the charts show: :data:`~web.sources.FORMATION` (the default) or
        :data:`~web.sources.TRACKING`; the swarm RMS follows."""
        if metric not in ERROR_CHOICES:
            raise ValueError(f"metric must be one of {tuple(ERROR_CHOICES)}, got {metric!r}")
        with self._lock:
            if metric != self.metric:
                self.metric = metric
                self._chart_ids = None  # rebuilt (titles) at the next step
            if self.dd_metric.value != ERROR_CHOICES[metric]:
                self.dd_metric.value = ERROR_CHOICES[metric]

    def toggle_play(self) -> None:
        """Play or pause the replay."""
        if self.clock is None:
            return
        with self._lock:
            if self.clock.playing:
                self.clock.pause()
            else:
                self.clock.play()
            self.btn_play.label = "Pause" if self.clock.playing else "Play"

    def set_speed(self, speed: float) -> None:
        """Replay speed (sim seconds per wall second)."""
        if self.clock is not None:
            with self._lock:
                self.clock.set_speed(speed)

    def set_layout(self, layout: str) -> None:
        """Compare mode: ``"side by side"`` (a grid, two columns for up to four runs,
        one formation's width plus a gap apart) or ``"overlaid"``."""
        if layout not in ("overlaid", "side by side"):
            raise ValueError(f"layout must be 'overlaid' or 'side by side', got {layout!r}")
        with self._lock:
            n = len(self.layers)
            cols = max(1, math.ceil(math.sqrt(n)))
            pitch = max(_formation_width(layer.source) for layer in self.layers)
            pitch += self.cfg.side_by_side_gap + 0.5 * self.cfg.drone_size
            overlaid = layout == "overlaid"
            for k, layer in enumerate(self.layers):
                row, col = divmod(k, cols)
                layer.root_frame.position = ((0.0, 0.0, 0.0) if overlaid
                                             else (col * pitch, -row * pitch, 0.0))
                # overlaid, the swarms coincide: one set of drone labels, names stacked
                layer.stack = k if overlaid else 0
                layer.show_drone_labels = not overlaid or k == 0
            self._reframe = True
            self._last_key = self._half_key = None

    # -- camera

    def _swarm_extent(self, frames: Sequence[Frame]) -> tuple[np.ndarray, float] | None:
        """The centroid (3,) of the alive drones of every layer, in the world [m], and
        the largest distance of one from it [m]; None if no drone has a position."""
        pts = [f.alive_positions + layer.offset for layer, f in zip(self.layers, frames,
                                                                    strict=True)]
        allp = np.concatenate(pts) if pts else np.zeros((0, 3))
        if not len(allp):
            return None
        centre = allp.mean(axis=0)
        return centre, float(np.linalg.norm(allp - centre, axis=1).max())

    def view_distance(self, radius: float, fov: float = math.radians(75.0)) -> float:
        """How far from the centroid the camera frames a swarm of ``radius`` [m] (the
        drawings' size included) with its margin (:attr:`ViewConfig.view_margin`), for a
        vertical field of view ``fov`` [rad]."""
        drawn = 2.0 * (radius + self.cfg.drone_size)
        span = max(drawn * self.cfg.view_margin, self.cfg.min_view_span)
        return 0.5 * span / math.tan(0.5 * fov)

    def _set_camera(self) -> None:
        """The camera new clients start with: on the swarm as it is now."""
        t = self.current_time()
        frames = [layer.source.frame(t) for layer in self.layers]
        box = None if any(f is None for f in frames) else self._swarm_extent(frames)
        if box is None:
            self.server.initial_camera.position = (-8.0, -8.0, 6.0)
            self.server.initial_camera.look_at = (0.0, 0.0, 1.0)
            return
        centre, radius = box
        self.camera_target, self.camera_radius = centre, radius
        self.server.initial_camera.look_at = tuple(centre)
        self.server.initial_camera.position = tuple(
            centre + VIEW_DIRECTION * self.view_distance(radius))
        self.server.initial_camera.up = (0.0, 0.0, 1.0)
        self._move_ground(centre)
        self.camera_set = True

    def _move_ground(self, centre: np.ndarray) -> None:
        # in whole sections, so the grid lines do not seem to slide under the swarm
        sec = 5.0
        pos = (round(float(centre[0]) / sec) * sec, round(float(centre[1]) / sec) * sec, 0.0)
        if tuple(self.ground.position) != pos:
            self.ground.position = pos

    def _aim(self, client: Any, reframe: bool = False,
             direction: np.ndarray | None = None) -> None:
        """Translate one client's camera onto :attr:`camera_target`, keeping its viewing
        direction (unless ``direction``, towards the camera, is given) and its distance
        (``reframe``: the distance that frames the swarm)."""
        cam = client.camera
        try:
            look, pos, fov = np.array(cam.look_at), np.array(cam.position), float(cam.fov)
        except AssertionError:  # no camera message from this client yet
            return
        target = self.camera_target
        back = pos - look
        if not reframe and float(np.linalg.norm(target - look)) < 1e-3:
            return
        if reframe:
            norm = float(np.linalg.norm(back))
            if direction is None:
                direction = back / norm if norm > 1e-6 else VIEW_DIRECTION
            back = direction * self.view_distance(self.camera_radius,
                                                  fov if fov > 0 else math.radians(75.0))
        with client.atomic():
            cam.position = target + back  # (viser moves the look-at along with it)
            cam.look_at = target

    def _follow(self, frames: Sequence[Frame]) -> None:
        """Move the camera target towards the swarm's centroid and every connected
        client's camera with it (at ``chart_hz``, while "Follow swarm" is on)."""
        box = self._swarm_extent(frames)
        if box is None:
            return
        centre, radius = box
        self.camera_radius = radius
        far = max(4.0 * radius, self.cfg.min_view_span)
        if self.camera_target is None or np.linalg.norm(centre - self.camera_target) > far:
            self.camera_target = centre  # a seek or a jump: no slow glide across the scene
        else:  # a first-order lag: smooth at chart_hz, one time constant behind
            gain = 1.0 - math.exp(-1.0 / (self.cfg.chart_hz * self.cfg.follow_tau_s))
            self.camera_target = self.camera_target + gain * (centre - self.camera_target)
        self._move_ground(self.camera_target)
        if not self.cb_follow.value:
            return
        reframe, self._reframe = self._reframe, False
        for client in self.server.get_clients().values():
            self._aim(client, reframe)

    def _on_client_connect(self, client: Any) -> None:
        """Start a new client on the swarm as it is now, framed from the default side
        (its first camera report is viser's default pose, no choice of the user's)."""
        with self._lock:
            if self.camera_target is not None:
                self._aim(client, reframe=True, direction=VIEW_DIRECTION)

    # -- charts

    def _series_labels(self) -> list[tuple[str, tuple[int, int, int]]]:
        out = []
        for layer in self.layers:
            for i, d in enumerate(layer.ids):
                prefix = f"{_short(layer.source.controller)} " if self.compare else ""
                out.append((f"{prefix}d{d}", layer.color_of(i)))
        return out

    def error_titles(self) -> tuple[str, str]:
        """The titles of the error chart and (compare) of the RMS chart."""
        if self.metric == FORMATION:
            return "Formation error [m]", "Swarm RMS formation error [m]"
        if not self.formation_known:
            return ("Tracking error ‖p − r‖ [m] (no scenario: formation error unknown)",
                    "Swarm RMS tracking error [m] (no scenario)")
        return "Tracking error ‖p − r‖ [m]", "Swarm RMS tracking error [m]"

    def _error_note(self) -> str:
        if self.metric == FORMATION:
            text = ("Formation error: each drone's distance from its slot relative to the "
                    "current leader's actual position (the slots turn with the path when "
                    "formation.frame = \"path\"), as metrics.json and compare.json measure "
                    "it; zero for the leader; swarm RMS over the alive followers.")
            if self.formation_note:
                text += f" Unknown for some runs: {self.formation_note}."
        else:
            text = ("Tracking error ‖p − r‖: each drone's distance from its own position "
                    "reference; swarm RMS over the alive drones.")
            if self.formation_note:
                text += (f" The formation error needs the scenario ({self.formation_note}; "
                         "live: swarm web --scenario).")
        return f"<small>{text}</small>"

    def _rebuild_charts(self) -> None:
        gui = self.server.gui
        for h in (self.plot_err, self.plot_rms, self.plot_alt):  # the rotor chart: below
            if h is not None:
                h.remove()
        drones = self._series_labels()
        x = viser.uplot.Series(label="t [s]")
        scales = {"x": viser.uplot.Scale(time=False, auto=True)}
        per_drone = tuple(viser.uplot.Series(label=lab, stroke=_css(c), width=1.5)
                          for lab, c in drones) or (viser.uplot.Series(label="no drones yet"),)
        empty = (np.zeros(1),) * (1 + len(per_drone))
        rms_series = tuple(
            viser.uplot.Series(label=f"RMS {_short(layer.source.controller)}"
                               if self.compare else "swarm RMS",
                               stroke=_css(layer.color_of(0) if self.compare else (0, 0, 0)),
                               width=2.5)
            for layer in self.layers)
        err_title, rms_title = self.error_titles()
        if self.compare:  # per drone of every run, then the RMS curves in a chart of their own
            self.plot_err = gui.add_uplot(empty, (x, *per_drone), title=err_title,
                                          scales=scales, aspect=1.8, order=40)
            self.plot_rms = gui.add_uplot(
                (np.zeros(1),) * (1 + len(rms_series)), (x, *rms_series),
                title=rms_title, scales=scales, aspect=1.8, order=41)
        else:  # per drone and the swarm RMS in one chart
            self.plot_err = gui.add_uplot((*empty, np.zeros(1)), (x, *per_drone, *rms_series),
                                          title=err_title, scales=scales,
                                          aspect=1.8, order=40)
            self.plot_rms = None
        if self._err_note is None:
            self._err_note = gui.add_markdown(self._error_note(), order=40.5)
        else:
            self._err_note.content = self._error_note()
        self.plot_alt = gui.add_uplot(empty, (x, *per_drone), title="Altitude z [m]",
                                      scales=scales, aspect=1.8, order=42)
        options = [ROTOR_ALL] + [lab for lab, _ in drones]
        self.dd_rotor.options = options
        if self._rotor_choice not in options:
            self._rotor_choice = ROTOR_ALL
            self.dd_rotor.value = ROTOR_ALL
        self._build_rotor_chart()
        self._chart_ids = tuple(layer.ids for layer in self.layers)
        self._last_key = self._half_key = None

    def _build_rotor_chart(self) -> None:
        if self.plot_rotor is not None:
            self.plot_rotor.remove()
        x = viser.uplot.Series(label="t [s]")
        if self._rotor_choice == ROTOR_ALL:
            series = (viser.uplot.Series(label="min", stroke="#1f77b4", width=1.5),
                      viser.uplot.Series(label="max", stroke="#d62728", width=1.5))
        else:
            colours = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728")
            series = tuple(viser.uplot.Series(label=f"ω{k + 1}", stroke=colours[k], width=1.5)
                           for k in range(4))
        self.plot_rotor = self.server.gui.add_uplot(
            (np.zeros(1),) * (1 + len(series)), (x, *series),
            title=f"Rotor speed [rad/s] ({self._rotor_choice})",
            scales={"x": viser.uplot.Scale(time=False, auto=True)}, aspect=1.8, order=43)
        self._rotor_rebuild = False

    def _update_charts(self, hists: list[History], secondary: bool) -> None:
        """The error (and RMS) charts, of :attr:`metric`; the altitude and rotor charts
        too if ``secondary``."""
        if any(len(h.t) == 0 for h in hists):
            return
        ts = hists[0].t
        if self.compare:
            ts = np.linspace(max(h.t[0] for h in hists), max(h.t[-1] for h in hists),
                             self.cfg.chart_points)

        def on_axis(h: History, y: np.ndarray) -> np.ndarray:
            return y if h.t is ts else np.interp(ts, h.t, y)

        errs, alts, rmss, rotors = [], [], [], []
        for h in hists:
            err, rms = h.errors(self.metric)
            n = err.shape[1]
            errs += [on_axis(h, err[:, i]) for i in range(n)]
            alts += [on_axis(h, h.altitude[:, i]) for i in range(n)]
            rmss.append(on_axis(h, rms))
            rotors += [np.stack([on_axis(h, h.rotor_speed[:, i, r]) for r in range(4)], axis=1)
                       for i in range(n)]
        if self.plot_rms is None:
            self.plot_err.data = (ts, *errs, *rmss)
        else:
            self.plot_err.data = (ts, *errs)
            self.plot_rms.data = (ts, *rmss)
        if not secondary:
            return
        self.plot_alt.data = (ts, *alts)
        if self._rotor_choice == ROTOR_ALL:
            allr = np.concatenate(rotors, axis=1)
            self.plot_rotor.data = (ts, allr.min(axis=1), allr.max(axis=1))
        else:
            labels = [lab for lab, _ in self._series_labels()]
            r = rotors[labels.index(self._rotor_choice)]
            self.plot_rotor.data = (ts, *(r[:, k] for k in range(4)))

    # -- the loop

    def current_time(self) -> float | None:
        """Replay time [s], or None for live."""
        return None if self.clock is None else self.clock.t

    def step(self) -> None:
        """One update: poses every call; charts, trails and text every
        ``pose_hz / chart_hz`` calls."""
        with self._lock:
            slow = self._tick % max(1, round(self.cfg.pose_hz / self.cfg.chart_hz)) == 0
            self._tick += 1
            t = self.current_time()
            frames = [layer.source.frame(t) for layer in self.layers]
            if any(f is None for f in frames):
                return
            changed = False
            for layer, f in zip(self.layers, frames, strict=True):
                changed |= layer.ensure_drones(f.drone_ids)
            if changed or self._chart_ids != tuple(layer.ids for layer in self.layers):
                self._rebuild_charts()
            if self._rotor_rebuild:
                self._build_rotor_chart()
                self._last_key = self._half_key = None
            if self.live and not self.camera_set:
                self._set_camera()
            if slow:  # the camera too: it may still be gliding onto a paused swarm
                self._follow(frames)
            status = tuple((tuple(f.alive.tolist()), f.leader) for f in frames)
            key = (tuple(f.t for f in frames), status)
            if key == self._last_key:  # a paused replay or a silent bus: nothing more to send
                if slow and self.live:
                    self._update_text(frames, t, full=True)  # says how long it has been silent
                return
            with self.server.atomic():  # one batch per update, however many nodes change
                for layer, f in zip(self.layers, frames, strict=True):
                    layer.update_poses(f, bool(self.cb_wind.value) and layer.source.has_wind)
                if not slow:
                    return
                # charts of errors, trails, labels and time at chart_hz; altitude and rotor
                # charts and the wind grid at half that, on alternate updates
                self._slow_count += 1
                phase = self._slow_count % 2
                hists = [layer.source.history(t, self.cfg.chart_window_s, self.cfg.chart_points)
                         for layer in self.layers]
                self._update_charts(hists, secondary=phase == 0)
                for layer, f, h in zip(self.layers, frames, hists, strict=True):
                    layer.update_trails(h.since(h.t[-1] - self.cfg.trail_s) if len(h.t) else h, f)
                    layer.update_labels(f)
                    if phase == 1:
                        layer.update_wind_grid(f, bool(self.cb_grid.value))
                if key != self._half_key:
                    self._half_key = key
                elif key is not None:
                    self._last_key = key  # both halves were sent for this state
                full = self._slow_count % self.cfg.text_every == 0 or status != self._status
                self._status = status
                self._update_text(frames, t, full)

    def _update_text(self, frames: list[Frame], t: float | None, full: bool) -> None:
        """Time (and the replay slider) always; the other fields if ``full``."""
        f0 = frames[0]
        self.txt_time.value = f"{f0.t:.2f}" + (f" / {self.clock.t_end:.2f}" if self.clock else "")
        if self.clock is not None:
            self.sl_time.value = round(f0.t, 2)
        if not full:
            return
        if self.clock is not None:
            rtf = self.clock.speed if self.clock.playing else 0.0
            self.txt_rtf.value = f"{rtf:.2f}" + ("" if self.clock.playing else " (paused)")
        else:
            now = time.monotonic()
            self._rtf_samples.append((now, f0.t))
            while len(self._rtf_samples) > 2 and now - self._rtf_samples[0][0] > 3.0:
                self._rtf_samples.popleft()
            (w0, s0), (w1, s1) = self._rtf_samples[0], self._rtf_samples[-1]
            self.txt_rtf.value = f"{(s1 - s0) / (w1 - w0):.2f}" if w1 - w0 > 0.2 else "-"
            src = self.layers[0].source
            stale = getattr(src, "seconds_since_last_message", lambda: None)()
            msg = src.stats().describe()
            if stale is not None and stale > 2.0:
                msg = f"silent for {stale:.0f} s | " + msg
            self.txt_msgs.value = msg
        parts = []
        for layer, f in zip(self.layers, frames, strict=True):
            lost = [f"d{d}" for d, a in zip(f.drone_ids, f.alive, strict=True) if not a]
            text = f"{int(f.alive.sum())}/{len(f.alive)} alive, leader d{f.leader}"
            if lost:
                text += ", lost " + " ".join(lost)
            parts.append((f"{_short(layer.source.controller)}: " if self.compare else "") + text)
        self.txt_drones.value = "; ".join(parts)
        last = []
        for layer in self.layers:
            evs = layer.source.events(t)
            if evs:
                last.append(evs[-1])
        if last:
            self.txt_event.value = max(last, key=lambda e: e.t).describe()

    def start(self) -> SwarmView:
        """Run :meth:`step` at ``pose_hz`` on viser's event loop.

        On the loop, not a thread of its own: the thread that sends an update is the one
        that makes it, so each update wakes one thread instead of two.
        """
        if not self._started:
            self._started = True
            loop = self.server.get_event_loop()
            loop.call_soon_threadsafe(self._on_loop, loop, loop.time())
        return self

    def _on_loop(self, loop: asyncio.AbstractEventLoop, due: float) -> None:
        if self._stop.is_set():
            return
        try:
            self.step()
        except Exception:  # keep serving; the counter shows it
            self.step_errors += 1
            if self.step_errors <= 3:
                log.exception("web view update failed")
        period = 1.0 / self.cfg.pose_hz
        due += period
        if due < loop.time() - period:  # fell behind: do not try to catch up
            due = loop.time()
        loop.call_at(due, self._on_loop, loop, due)

    @property
    def port(self) -> int:
        return self.server.get_port()

    @property
    def url(self) -> str:
        host = self.server.get_host()
        if host in ("0.0.0.0", "::", ""):
            host = "127.0.0.1"
        return f"http://{host}:{self.port}/"

    def close(self) -> None:
        """Stop the loop and the server."""
        self._stop.set()  # the loop's next call returns without rescheduling
        loop = self.server.get_event_loop()
        if self._started and getattr(loop, "_thread_id", None) != threading.get_ident():
            idle = threading.Event()  # set once an update in progress has finished
            with contextlib.suppress(RuntimeError):  # (a loop already closed)
                loop.call_soon_threadsafe(idle.set)
                idle.wait(timeout=5.0)
        self.server.stop()

    def __enter__(self) -> SwarmView:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _short(controller: str) -> str:
    """``consensus_ladrc`` -> ``cons LADRC``, ``decentralised_pd`` -> ``dec PD``, ..."""
    spec = CONTROLLERS.get(controller)
    if spec is None:
        return controller
    kind, coupling = spec
    return f"{'cons' if coupling == 'consensus' else 'dec'} {kind.upper()}"


def _long(controller: str) -> str:
    """``consensus_ladrc`` -> ``consensus LADRC``, ..."""
    spec = CONTROLLERS.get(controller)
    return controller if spec is None else f"{spec[1]} {spec[0].upper()}"


def _formation_width(source: Source) -> float:
    """The widest the formation got, horizontally [m]: the largest diagonal of the
    drones' bounding box at one sample of a replay (a guess for other sources)."""
    state = getattr(source, "state", None)
    if state is None:
        return 5.0
    xy = state[:, :, 0:2]
    with warnings.catch_warnings():  # samples with no finite position
        warnings.simplefilter("ignore", RuntimeWarning)
        width = np.hypot(*(np.nanmax(xy, axis=1) - np.nanmin(xy, axis=1)).T)
    width = width[np.isfinite(width)]
    return float(width.max()) if width.size else 5.0


def _css(c: tuple[int, int, int]) -> str:
    return "#{:02x}{:02x}{:02x}".format(*c)


def _palette_note(layer: _Layer) -> str:
    return " ".join(f"<span style='color:{_css(layer.color_of(i))}'>d{d}</span>"
                    for i, d in enumerate(layer.ids or layer.source.drone_ids))


def serve(source: Source | CompareSource, host: str = "127.0.0.1", port: int = 0, *,
          config: ViewConfig | None = None, playing: bool = True) -> SwarmView:
    """Start a viser server showing ``source`` and its update loop.

    Args:
        source: what to show (replay, live or compare).
        host: the address to bind (127.0.0.1: this machine only).
        port: the TCP port (0: any free one; see :attr:`SwarmView.port`).
        config: rates, windows and sizes.
        playing: a replay starts playing.

    Returns:
        The running view; call :meth:`SwarmView.close` to stop it.
    """
    server = viser.ViserServer(host=host, port=port, verbose=False)
    try:
        return SwarmView(server, source, config, playing=playing).start()
    except BaseException:
        server.stop()
        raise


def _block(view: SwarmView, announce: Callable[[str], None]) -> None:
    announce(f"swarm view: {view.url}  (Ctrl-C to stop)")
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass
    finally:
        view.close()


def replay_main(run_dir: str | Path, host: str = "127.0.0.1", port: int = 8080, *,
                announce: Callable[[str], None] = print) -> None:
    """Serve a run directory (or a compare run directory) until Ctrl-C.

    Args:
        run_dir: written by ``swarm run`` / ``swarm launch`` (or a compare run).
        host: the address to bind.
        port: the TCP port (0: any free one).
        announce: receives the line with the URL.

    Raises:
        web.sources.RunFormatError: the directory does not hold a readable run.
    """
    _block(serve(load_source(run_dir), host, port), announce)


def scenario_settings(scenario: Any) -> dict[str, Any]:
    """What the live view takes from a ``swarm.scenario.Scenario`` (duck-typed):
    ``drone_ids``, ``edges`` (formation edges, undirected), ``leader``, ``controller``
    (the controller kind), ``name``, ``wind_field`` (``swarm.wind.WindField`` of the
    scenario's wind and seed, when that module imports) and ``scenario`` itself (a real
    ``Scenario`` only: the formation error needs its offsets, frame and path)."""
    if scenario is None:
        return {}
    out: dict[str, Any] = {}
    if isinstance(scenario, Scenario):
        out["scenario"] = scenario
    ids = getattr(scenario, "drone_ids", None)
    if ids is not None:
        out["drone_ids"] = [int(i) for i in ids]
    formation = getattr(scenario, "formation", None)
    edges = getattr(formation, "edges", None)
    if edges:
        out["edges"] = sorted({(min(int(a), int(b)), max(int(a), int(b))) for a, b in edges
                               if int(a) != int(b)})
    if getattr(formation, "leader", None) is not None:
        out["leader"] = int(formation.leader)
    kind = getattr(getattr(scenario, "controller", None), "kind", None)
    if kind:
        n = len(getattr(scenario, "drones", ()))
        out["controller"] = f"consensus_{kind}" if n > 1 else str(kind)
    if getattr(scenario, "name", None):
        out["name"] = str(scenario.name)
    try:
        from swarm.wind import WindField

        out["wind_field"] = WindField(scenario.wind, scenario.seed)
    except (ImportError, AttributeError, TypeError, ValueError):
        pass
    return out


def live_source(bus: Any, scenario: Any = None, **overrides: Any) -> LiveSource:
    """A :class:`~web.sources.LiveSource` on ``bus``, configured from ``scenario`` (if
    given) and then ``overrides`` (any :class:`LiveSource` keyword, or ``drone_ids``)."""
    settings = {**scenario_settings(scenario), **overrides}
    name = settings.pop("name", None)
    source = LiveSource(bus, settings.pop("drone_ids", None), **settings)
    if name:
        source.name = name
    source.frame_points = planned_path(scenario)
    return source


def planned_path(scenario: Any) -> np.ndarray | None:
    """Where the scenario's drones are meant to fly, ``(K, 3)`` (their world-frame
    offsets about the path; None without a scenario). Kept on the live source as
    ``frame_points``; the camera frames the swarm as it is, not this."""
    try:
        from swarm.trajectory import evaluate
    except ImportError:
        return None
    if scenario is None or not hasattr(scenario, "trajectory"):
        return None
    t = np.linspace(0.0, scenario.duration_s, 400)
    path = evaluate(scenario.trajectory, t)[:, 0:3]
    offsets = np.array([d.offset_m for d in scenario.drones], dtype=float)
    return (path[:, None, :] + offsets[None]).reshape(-1, 3)


def live_on_bus(host: str = "127.0.0.1", port: int = 0, *,
                announce: Callable[[str], None] = print
                ) -> Callable[[Any, Any, str], SwarmView]:
    """A callback for ``swarm launch --web``: ``callback(bus, scenario, run_id)`` starts
    the live view on the launcher's own bus (no second Zenoh session), announces its
    URL and returns the running view; it stops with the process.

    Args:
        host: the address to bind.
        port: the TCP port (0: any free one).
        announce: receives the line with the URL.
    """
    views: list[SwarmView] = []

    def on_bus(bus: Any, scenario: Any, run_id: str) -> SwarmView:
        view = serve(live_source(bus, scenario), host, port)
        views.append(view)  # keeps it referenced for the launch's lifetime
        announce(f"live view of run {run_id}: {view.url}")
        return view

    on_bus.views = views  # type: ignore[attr-defined]
    return on_bus


def live_main(bus: Any, host: str = "127.0.0.1", port: int = 8080, *,
              scenario: Any = None, drone_ids: Sequence[int] | None = None,
              announce: Callable[[str], None] = print) -> None:
    """Serve the drones on a bus until Ctrl-C (``swarm web``).

    Args:
        bus: has ``subscribe_states(callback)`` and ``watch_alive(callback)``
            (``swarm.transport.ZenohBus`` or ``InProcessHub().bus(run_id)``).
        host: the address to bind.
        port: the TCP port (0: any free one).
        scenario: the run's ``Scenario``, if known: drone ids, formation edges, leader,
            controller kind, the wind field for the arrows, and what the formation error
            needs (without it the charts can show only the tracking error).
        drone_ids: the drones to show (None: the scenario's, else all heard from).
        announce: receives the line with the URL.
    """
    overrides = {} if drone_ids is None else {"drone_ids": list(drone_ids)}
    _block(serve(live_source(bus, scenario, **overrides), host, port), announce)
