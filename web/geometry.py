"""Geometry of the scene, as pure functions of arrays: attitude quaternions, the drone's
mesh, polylines, label sizes, the interpolated wind grid, and the edges to draw when no
formation graph is known.

Frames: inertial, z up, metres; body attitude ``R = Rz(psi) Ry(theta) Rx(phi)`` (ZYX
Euler: theta pitch, phi roll, psi yaw [rad]), the convention of the run directory.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import numpy as np

from swarm.model.dynamics import quat_wxyz_from_euler  # (the model's convention)

__all__ = [
    "LABEL_HEIGHT",
    "LABEL_LIFT",
    "default_edges",
    "drawn_edges",
    "label_layout",
    "padded",
    "polyline_segments",
    "quadrotor_mesh",
    "quat_wxyz_from_euler",
    "wind_grid",
]

LABEL_HEIGHT = 0.15  # label text height per nearest-neighbour distance
LABEL_LIFT = 0.3  # label height above its drone per nearest-neighbour distance


def default_edges(drone_ids: Sequence[int] | np.ndarray, positions: np.ndarray | None = None
                  ) -> list[tuple[int, int]]:
    """Lines to draw between drones when no formation graph is known: neither a manifest
    with edges nor a scenario (whose graph, pinning included, is
    :func:`swarm.analysis.report.graph_edges`). A guess for the eye, not the formation's graph.

    A complete graph for N <= 4; otherwise a nearest-neighbour chain: start at the first
    drone and repeatedly link the nearest drone not yet in the chain.

    Args:
        drone_ids: (N,) drone ids.
        positions: (N, 3) positions [m] for the chain (None: chain in id order).

    Returns:
        Edges as pairs of drone ids.
    """
    ids = [int(i) for i in drone_ids]
    n = len(ids)
    if n <= 4:
        return [(ids[a], ids[b]) for a in range(n) for b in range(a + 1, n)]
    if positions is None:
        return list(itertools.pairwise(ids))
    pos = np.asarray(positions, dtype=np.float64)
    order = [0]
    left = set(range(1, n))
    while left:
        last = pos[order[-1]]
        nxt = min(left, key=lambda j: float(np.linalg.norm(pos[j] - last)))
        order.append(nxt)
        left.remove(nxt)
    return [(ids[a], ids[b]) for a, b in itertools.pairwise(order)]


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


def padded(points: np.ndarray, k: int) -> np.ndarray:
    """(k, 3): the last k points, padded at the front by repeating the first."""
    if len(points) == 0:
        return np.zeros((k, 3))
    points = points[-k:]
    if len(points) < k:
        points = np.concatenate([np.repeat(points[:1], k - len(points), axis=0), points])
    return points


def polyline_segments(points: np.ndarray) -> np.ndarray:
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



def drawn_edges(pairs: Sequence[Sequence[int]]) -> list[tuple[int, int]]:
    """Directed ``(listener, talker)`` pairs as the links to draw: each once, as
    ``(low id, high id)``, sorted, without self-loops."""
    return sorted({(min(int(a), int(b)), max(int(a), int(b))) for a, b in pairs
                   if int(a) != int(b)})
