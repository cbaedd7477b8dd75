"""Formation slots: where each drone belongs on the plan, in the world or the path frame.

A drone's offset ``delta_i`` is given in the scenario relative to the leader. In the
``world`` frame it stays fixed; in the ``path`` frame it turns with the path's heading
``h(t)`` (:mod:`swarm.trajectory`), as a formation that follows its leader round a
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

from swarm.scenario import Scenario
from swarm.trajectory import T_HEADING, evaluate


@numba.njit(cache=True, error_model="numpy")
def slot_kernel(row: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    """Slot kinematics ``out (9,)`` ``[S, S', S'']`` for body offset ``b (3,)`` at the
    trajectory row ``row (N_TRAJ,)``."""
    h, w, al = row[T_HEADING], row[T_HEADING + 1], row[T_HEADING + 2]
    ch, sh = (1.0, 0.0) if h == 0.0 else (math.cos(h), math.sin(h))  # (world frame: 0)
    ox = ch * b[0] - sh * b[1]
    oy = sh * b[0] + ch * b[1]
    out[0], out[1], out[2] = row[0] + ox, row[1] + oy, row[2] + b[2]
    out[3], out[4], out[5] = row[3] - w * oy, row[4] + w * ox, row[5]
    out[6] = row[6] - al * oy - w * w * ox
    out[7] = row[7] + al * ox - w * w * oy
    out[8] = row[8]


@numba.njit(cache=True, error_model="numpy")
def slots_kernel(row: np.ndarray, offsets: np.ndarray, out: np.ndarray) -> None:
    """:func:`slot_kernel` for ``K`` offsets ``(K, 3)`` into ``out (K, 9)``."""
    for k in range(offsets.shape[0]):
        slot_kernel(row, offsets[k], out[k])


def world_offsets(scenario: Scenario, t: np.ndarray) -> np.ndarray:
    """Each drone's scenario offset as it stands in the world at times ``t (T,)``:
    ``(T, N, 3)`` [m] (fixed in the world frame, turned by the heading in the path
    frame). A drone's slot relative to the leader's is the difference of two rows."""
    offsets = np.array([d.offset_m for d in scenario.drones], dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    if scenario.formation.frame == "world":
        return np.broadcast_to(offsets, (t.size, *offsets.shape))
    h = evaluate(scenario.trajectory, t)[:, T_HEADING]
    ch, sh = np.cos(h)[:, None], np.sin(h)[:, None]
    out = np.empty((t.size, *offsets.shape))
    out[..., 0] = ch * offsets[:, 0] - sh * offsets[:, 1]
    out[..., 1] = sh * offsets[:, 0] + ch * offsets[:, 1]
    out[..., 2] = offsets[:, 2]
    return out
