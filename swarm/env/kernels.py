"""The environment's per-decision arithmetic, compiled: formation errors and distances,
the reward, the observations. Each is what a few dozen numpy calls on ``(B, N, ...)``
arrays computed (:class:`swarm.env.core.FormationCore` documents the quantities), at a
few microseconds a decision instead of tens per call: with three agents numpy's
per-call cost, not the arithmetic, was most of a decision.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from swarm.formation.references import REF_CONSENSUS, REF_TRAJECTORY

OWN_WIDTH = 17  # the agent's own part of an observation (formation_v0's layout)
NEIGHBOUR_WIDTH = 7  # per neighbour: relative position, relative velocity, mask

R_ALIVE, R_CRASH, R_COLLISION, R_TILT, R_VOLUME = range(5)
REASONS = ("", "crash", "collision", "tilt", "volume")
"""Why an agent terminated, by code; a crash names the envelope's breach too."""


@numba.njit(cache=True)
def measure_kernel(x: np.ndarray, slots: np.ndarray, lead: np.ndarray, alive: np.ndarray,
                   err: np.ndarray, dist: np.ndarray) -> None:
    """Formation errors and distances after a decision.

    Args:
        x: ``(B, N, 12)`` the drones' states.
        slots: ``(N, 3)`` their slots on the plan now [m].
        lead: ``(B,)`` each copy's leader index (a copy with none, -1, is the caller's:
            its errors are written as if drone 0 led).
        alive: ``(B, N)``.
        err: ``(B, N, 3)`` written: a follower's deviation from its slot less its
            leader's, the leader's own deviation [m].
        dist: ``(B, N, N)`` written: distances [m], inf unless both drones are alive.
    """
    B, N = alive.shape
    for b in range(B):
        ld = max(lead[b], 0)
        d0 = x[b, ld, 0] - slots[ld, 0]
        d1 = x[b, ld, 1] - slots[ld, 1]
        d2 = x[b, ld, 2] - slots[ld, 2]
        for i in range(N):
            if i == ld:
                err[b, i, 0], err[b, i, 1], err[b, i, 2] = d0, d1, d2
            else:
                err[b, i, 0] = (x[b, i, 0] - slots[i, 0]) - d0
                err[b, i, 1] = (x[b, i, 1] - slots[i, 1]) - d1
                err[b, i, 2] = (x[b, i, 2] - slots[i, 2]) - d2
            for j in range(N):
                if i != j and alive[b, i] and alive[b, j]:
                    dx = x[b, i, 0] - x[b, j, 0]
                    dy = x[b, i, 1] - x[b, j, 1]
                    dz = x[b, i, 2] - x[b, j, 2]
                    dist[b, i, j] = math.sqrt(dx * dx + dy * dy + dz * dz)
                else:
                    dist[b, i, j] = np.inf


@numba.njit(cache=True)
def terminate_kernel(x: np.ndarray, dist: np.ndarray, crashed: np.ndarray,
                     alive: np.ndarray, collision_m: float, cos_tilt: float,
                     lo: np.ndarray, hi: np.ndarray, why: np.ndarray) -> bool:
    """Which live agents terminate now, and why: ``why (B, N)`` (written) one of the
    :data:`REASONS` codes, in their order of precedence (the engine's crash, a
    collision, a tilt, leaving the volume ``[lo, hi]`` or a position that is not
    finite), ``R_ALIVE`` for the others. ``crashed (B, N)``: the engine stopped the drone. Returns
    whether any did."""
    B, N = alive.shape
    anyone = False
    for b in range(B):
        for i in range(N):
            why[b, i] = R_ALIVE
            if not alive[b, i]:
                continue
            xi = x[b, i]
            out = False
            for c in range(3):
                if not (lo[c] <= xi[c] <= hi[c]):  # (NaN too)
                    out = True
            if crashed[b, i]:
                why[b, i] = R_CRASH
            elif (dist[b, i] < collision_m).any():
                why[b, i] = R_COLLISION
            elif math.cos(xi[6]) * math.cos(xi[7]) < cos_tilt:
                why[b, i] = R_TILT
            elif out:
                why[b, i] = R_VOLUME
            anyone = anyone or why[b, i] != R_ALIVE
    return anyone


@numba.njit(cache=True)
def reward_kernel(err: np.ndarray, dist: np.ndarray, action: np.ndarray,
                  neutral: np.ndarray, before: np.ndarray, new: np.ndarray,
                  weights: np.ndarray, form: np.ndarray, sep: np.ndarray,
                  effort: np.ndarray, own: np.ndarray, shared: np.ndarray,
                  reward: np.ndarray) -> None:
    """The reward and its parts ``(B, N)`` (written), for the agents alive ``before`` the
    decision (zero for the others); ``new`` those that terminated in it.

    ``weights``: formation, separation, effort, termination penalty, local ratio, and
    the separation's distance ``min_sep_m``.
    """
    fw, sw, ew, tp, local, min_sep = (weights[0], weights[1], weights[2], weights[3],
                                      weights[4], weights[5])
    B, N = before.shape
    A = action.shape[2]
    for b in range(B):
        total = 0.0
        count = 0
        for i in range(N):
            e = err[b, i]
            f = math.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
            s = 0.0
            for j in range(N):
                s += max(1.0 - dist[b, i, j] / min_sep, 0.0)
            u = 0.0
            for k in range(A):
                du = action[b, i, k] - neutral[k]
                u += du * du
            u /= A
            form[b, i], sep[b, i], effort[b, i] = f, s, u
            o = 0.0
            if before[b, i]:
                o = -(fw * (f if math.isfinite(f) else 0.0) + sw * s + ew * u
                      + tp * (1.0 if new[b, i] else 0.0))
                count += 1
            own[b, i] = o
            total += o
        mean = total / max(count, 1)
        for i in range(N):
            alive = before[b, i]
            shared[b, i] = mean if alive else 0.0
            reward[b, i] = local * own[b, i] + (1.0 - local) * mean if alive else 0.0


@numba.njit(cache=True)
def observe_kernel(x: np.ndarray, err: np.ndarray, progress: float, dist: np.ndarray,
                   graph_nb: np.ndarray, radius: float, k: int, extra: np.ndarray,
                   lo: np.ndarray, hi: np.ndarray, out: np.ndarray) -> None:
    """Observations ``(B, N, D)`` float32 (written): the agent's own part, ``k``
    neighbour slots, then ``extra (B, N, E)``; NaN read as 0, each clipped to
    ``[lo, hi]``.

    A neighbour slot holds the ``k`` nearest drones (a stable sort by distance) among
    the live drones the agent may see: those within ``radius`` [m] if it is finite,
    else its graph neighbours ``graph_nb (N, N)``; their position and velocity relative
    to the agent's and a 1, or zeros where fewer are seen.
    """
    B, N = dist.shape[0], dist.shape[1]
    E = extra.shape[2]
    row = np.empty(OWN_WIDTH + NEIGHBOUR_WIDTH * k + E)
    near = np.empty(N)
    for b in range(B):
        for i in range(N):
            xi = x[b, i]
            row[0:8] = xi[0:8]
            row[8] = math.sin(xi[8])
            row[9] = math.cos(xi[8])
            row[10:13] = xi[9:12]
            row[13:16] = err[b, i]
            row[16] = progress
            if k:
                for j in range(N):
                    d = dist[b, i, j]
                    seen = d <= radius if math.isfinite(radius) else graph_nb[i, j]
                    near[j] = d if seen else np.inf
                order = np.argsort(near, kind="mergesort")
                for q in range(k):
                    o = OWN_WIDTH + NEIGHBOUR_WIDTH * q
                    j = order[q]
                    if math.isfinite(near[j]):
                        for c in range(6):
                            row[o + c] = x[b, j, c] - xi[c]
                        row[o + 6] = 1.0
                    else:
                        row[o:o + NEIGHBOUR_WIDTH] = 0.0
            row[OWN_WIDTH + NEIGHBOUR_WIDTH * k:] = extra[b, i]
            for c in range(row.shape[0]):
                v = np.float32(row[c])
                if math.isnan(v):
                    v = np.float32(0.0)
                out[b, i, c] = min(max(v, lo[c]), hi[c])


@numba.njit(cache=True)
def correct_kernel(mode: np.ndarray, base: np.ndarray, corr: np.ndarray,
                   scale: float) -> None:
    """Add a world-frame position correction ``scale * corr (M, 3)`` [m] to every
    drone's reference (``mode (M,)``, ``base (M, N_BASE)``, in place): the leader's slot
    becomes a consensus row with zero deviation (the same reference, bit for bit:
    ``x + 0.0 == x``) so that the correction can ride on it; a consensus row carries it
    in its deviation, any other row in its position."""
    for m in range(mode.shape[0]):
        if mode[m] == REF_TRAJECTORY:
            mode[m] = REF_CONSENSUS
        o = 3 if mode[m] == REF_CONSENSUS else 0
        for c in range(3):
            base[m, o + c] += corr[m, c] * scale
