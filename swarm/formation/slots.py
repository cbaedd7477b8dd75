"""Formation slots: where each drone belongs on the plan, in the world or the path frame.

A drone's offset ``delta_i`` is given in the scenario relative to the leader. In the
``world`` frame it stays fixed; in the ``path`` frame it turns with the path's heading
``h(t)`` (:mod:`swarm.formation.trajectory`), as a formation that follows its leader round a
corner does. With ``o = R(h) delta`` (a rotation about z; the vertical part unchanged),
``w = h'`` and ``al = h''``, the slot of drone ``i`` on the plan ``p(t)`` moves as::

    S_i   = p   + o
    S_i'  = p'  + w J o                 (J: +90 deg about z, J (x, y) = (-y, x))
    S_i'' = p'' + al J o - w^2 o_h      (o_h: o's horizontal part)

These are the rotating frame's terms that the feed-forward of a turning formation needs.
With ``h = w = al = 0`` (the world frame) ``S_i = p + delta`` exactly.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from swarm.formation.shapes import planned_offsets
from swarm.formation.trajectory import T_HEADING, evaluate
from swarm.scenario import Scenario


@numba.njit(cache=True, error_model="numpy")
def turned_kernel(pva: np.ndarray, h: float, w: float, al: float, b: np.ndarray,
                  out: np.ndarray) -> None:
    """``out (9,)`` ``[S, S', S'']``: body offset ``b (3,)`` from the point whose position,
    velocity and acceleration are ``pva[0:9]``, in a frame at heading ``h`` [rad] turning
    at ``w`` [rad/s] and ``al`` [rad/s^2] (the module docstring's formula). ``out`` may
    be ``pva``: each entry is written after the one it reads."""
    ch, sh = (1.0, 0.0) if h == 0.0 else (math.cos(h), math.sin(h))  # (world frame: 0)
    ox = ch * b[0] - sh * b[1]
    oy = sh * b[0] + ch * b[1]
    out[0], out[1], out[2] = pva[0] + ox, pva[1] + oy, pva[2] + b[2]
    out[3], out[4], out[5] = pva[3] - w * oy, pva[4] + w * ox, pva[5]
    out[6] = pva[6] - al * oy - w * w * ox
    out[7] = pva[7] + al * ox - w * w * oy
    out[8] = pva[8]


@numba.njit(cache=True, error_model="numpy")
def slot_kernel(row: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    """Slot kinematics ``out (9,)`` ``[S, S', S'']`` for body offset ``b (3,)`` at the
    trajectory row ``row (N_TRAJ,)``."""
    turned_kernel(row, row[T_HEADING], row[T_HEADING + 1], row[T_HEADING + 2], b, out)


def unturned(pva: np.ndarray, h: np.ndarray, w: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The inverse of :func:`turned_kernel` with ``al = 0``, for ``K`` rows at once: the
    point ``(K, 9)`` from which body offsets ``b (K, 3)``, at headings ``h (K,)`` turning
    at ``w (K,)``, put drones whose position, velocity and acceleration are ``pva (K,
    9)`` (what a follower that is told no plan reads from its talkers)."""
    ch, sh = np.cos(h), np.sin(h)
    ox, oy = ch * b[:, 0] - sh * b[:, 1], sh * b[:, 0] + ch * b[:, 1]
    out = np.array(pva, dtype=np.float64)
    out[:, 0] -= ox
    out[:, 1] -= oy
    out[:, 2] -= b[:, 2]
    out[:, 3] += w * oy
    out[:, 4] -= w * ox
    out[:, 6] += w * w * ox
    out[:, 7] += w * w * oy
    return out


@numba.njit(cache=True, error_model="numpy")
def slots_kernel(row: np.ndarray, offsets: np.ndarray, out: np.ndarray) -> None:
    """:func:`slot_kernel` for ``K`` offsets ``(K, 3)`` into ``out (K, 9)``."""
    for k in range(offsets.shape[0]):
        slot_kernel(row, offsets[k], out[k])


def world_offsets(scenario: Scenario, t: np.ndarray,
                  losses: list[tuple[int, int]] | None = None) -> np.ndarray:
    """Each drone's offset from the plan's point as it stands in the world at times ``t
    (T,)``: ``(T, N, 3)`` [m] (fixed in the world frame, turned by the heading in the
    path frame), through the scenario's shape changes and re-assignments after the
    ``losses`` ``(tick, drone index)`` (default: its ``[[loss]]``;
    :func:`swarm.formation.shapes.planned_offsets`). A drone's slot relative to the
    leader's is the difference of two rows."""
    t = np.asarray(t, dtype=np.float64)
    f = scenario.formation
    if f.changes or (f.assign == "nearest" and (scenario.losses or losses)):
        return planned_offsets(scenario, t, losses)  # (already in the world)
    fixed = np.array([d.offset_m for d in scenario.drones], dtype=np.float64)
    offsets = np.broadcast_to(fixed, (t.size, *fixed.shape))
    if f.frame == "world":
        return offsets
    h = evaluate(scenario.trajectory, t)[:, T_HEADING]
    ch, sh = np.cos(h)[:, None], np.sin(h)[:, None]
    out = np.empty(offsets.shape)
    out[..., 0] = ch * offsets[..., 0] - sh * offsets[..., 1]
    out[..., 1] = sh * offsets[..., 0] + ch * offsets[..., 1]
    out[..., 2] = offsets[..., 2]
    return out
