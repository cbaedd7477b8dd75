"""The leader's detours off the plan (``[[leader.detour]]``) as a pure function of time.

A detour ``k`` (:class:`swarm.scenario.Detour`) moves the leader's reference off its
slot of the plan by ``offset_m`` (world frame) and back, with the quintic smoothstep
``s(u) = 10 u^3 - 15 u^4 + 6 u^5`` of ``u`` clamped to ``[0, 1]``::

    d_k(t) = offset_k (s(u_in) - s(u_out)),
    u_in  = (t - start_k) / ramp_k,
    u_out = (t - (start_k + duration_k - ramp_k)) / ramp_k

and the detours sum: ``d(t) = sum_k d_k(t)``. Its derivatives are ``d' = offset (s'(u_in)
- s'(u_out)) / ramp`` and ``d'' = offset (s''(u_in) - s''(u_out)) / ramp^2``, with

    s'(u)  = 30 u^2 (1 - u)^2,   s''(u) = 60 u (1 - u) (1 - 2 u)   on [0, 1], 0 outside.

``s``, ``s'`` and ``s''`` are 0 and 1, 0, 0 at ``u = 0`` and ``u = 1``, so the offset,
its velocity and its acceleration are continuous (C2); the jerk ``s'''/ramp^3`` steps,
by at most ``60 |offset| / ramp^3``, at the four ends of the ramps. Between the ramps
the leader flies its slot plus ``offset``, still at the plan's speed.

Every product is written out (no powers, no matrix products), so an entry is the same
double however many times are evaluated together: the engine evaluates one time, or a
block of them, and must get the same bits (:mod:`swarm.formation.references`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from swarm.scenario import Detour

N_DETOUR = 9
"""Columns of :func:`evaluate`'s rows: the offset (3) [m], its velocity (3) [m/s] and
acceleration (3) [m/s^2]."""
D_POS, D_VEL, D_ACC = 0, 3, 6  # the first column of each


def smoothstep(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``s(u), s'(u), s''(u)`` of ``u = clip(x, 0, 1)`` (see the module docstring), each
    shaped like ``x``; the derivatives are with respect to ``x`` (0 outside [0, 1])."""
    u = np.clip(x, 0.0, 1.0)
    w = 1.0 - u
    s = u * u * u * (10.0 + u * (-15.0 + 6.0 * u))
    ds = 30.0 * (u * u) * (w * w)
    dds = 60.0 * u * w * (1.0 - 2.0 * u)
    return s, ds, dds


def evaluate(detours: Sequence[Detour], t: np.ndarray) -> np.ndarray:
    """The summed detour offset at times ``t (T,)`` [s]: rows ``(T, N_DETOUR)``, ``[d (3)
    [m], d' (3) [m/s], d'' (3) [m/s^2]]``; zeros without detours."""
    t = np.asarray(t, dtype=np.float64)
    out = np.zeros((t.size, N_DETOUR))
    for d in detours:
        ramp = d.ramp_s
        s_in, ds_in, dds_in = smoothstep((t - d.start_s) / ramp)
        s_out, ds_out, dds_out = smoothstep((t - (d.start_s + d.duration_s - ramp)) / ramp)
        offset = np.asarray(d.offset_m, dtype=np.float64)
        out[:, D_POS:D_POS + 3] += (s_in - s_out)[:, None] * offset
        out[:, D_VEL:D_VEL + 3] += ((ds_in - ds_out) / ramp)[:, None] * offset
        out[:, D_ACC:D_ACC + 3] += ((dds_in - dds_out) / (ramp * ramp))[:, None] * offset
    return out


def jerk_max(detours: Sequence[Detour]) -> float:
    """An upper bound of the summed offset's jerk ``|d'''|`` [m/s^3]: ``|s'''| <= 60``,
    so ``sum_k 60 |offset_k| / ramp_k^3``. Holding ``d''`` constant over ``tau`` seconds
    (as the engine does between exchanges) errs by at most ``jerk tau`` in acceleration,
    ``jerk tau^2 / 2`` in velocity and ``jerk tau^3 / 6`` in position."""
    return sum(60.0 * float(np.linalg.norm(d.offset_m)) / d.ramp_s**3 for d in detours)
