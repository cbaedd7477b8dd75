"""The leader's reference trajectory as a pure function of time.

Each evaluation returns rows ``(T, N_TRAJ)``: position (3) [m], velocity (3) [m/s],
acceleration (3) [m/s^2], yaw (1) [rad], then the path's heading (1) [rad] with its
rate [rad/s] and its second derivative [rad/s^2]. The heading is the direction of the
path's horizontal tangent (before the start and after the end, the tangent there; a
hover's is its yaw reference): formations whose offsets are in the path frame turn
with it. Closed paths (circle, lemniscate) are traversed with a phase whose rate ramps
up smoothly over ``ramp_s`` after ``start_s``, so the reference velocity has no step.
Waypoint paths blend their corners (and the start and stop) under an acceleration
limit ``accel_mps2``, so velocity and acceleration are continuous (:func:`_waypoints`).
Every derivative column is the true derivative of the one it follows.
"""

from __future__ import annotations

import itertools
from typing import NamedTuple

import numpy as np

from swarm.scenario import Trajectory

N_TRAJ = 13
"""Columns of a trajectory row: p (3), v (3), a (3), yaw, heading, its rate and acceleration."""
T_HEADING = 10  # the heading's column; its rate and acceleration follow


def _phase(traj: Trajectory, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Phase [rad], its rate [rad/s] and its second derivative of the closed paths."""
    rate = 2.0 * np.pi / traj.period_s
    tau = np.maximum(t - traj.start_s, 0.0)
    ramp = traj.ramp_s
    if ramp <= 0:
        return rate * tau, np.where(t >= traj.start_s, rate, 0.0), np.zeros_like(t)
    in_ramp = tau < ramp
    s = np.where(in_ramp, tau**2 / (2.0 * ramp), tau - ramp / 2.0)
    ds = np.where(in_ramp, tau / ramp, 1.0)
    dds = np.where(in_ramp & (t >= traj.start_s), 1.0 / ramp, 0.0)
    return rate * s, rate * ds, rate * dds


def evaluate(traj: Trajectory, t: np.ndarray) -> np.ndarray:
    """Rows ``(T, N_TRAJ)`` at times ``t (T,)`` [s]."""
    t = np.asarray(t, dtype=np.float64)
    out = np.zeros((t.size, N_TRAJ))
    out[:, 9] = traj.yaw_rad
    c = np.asarray(traj.position_m)
    if traj.kind == "hover":
        out[:, 0:3] = c
        out[:, T_HEADING] = traj.yaw_rad
        return out
    if traj.kind == "waypoints":
        return _waypoints(traj, t, out)
    ph, dph, ddph = _phase(traj, t)
    r = traj.radius_m
    if traj.kind == "circle":
        # Starts at centre + (r, 0): the leader sits there before start_s.
        p = np.stack([r * np.cos(ph), r * np.sin(ph)], axis=1)
        dp = np.stack([-r * np.sin(ph), r * np.cos(ph)], axis=1)  # d/dphase
        ddp = -p
        dddp = -dp
    else:  # lemniscate of Gerono: x = r sin(ph), y = (r/2) sin(2 ph)
        p = np.stack([r * np.sin(ph), 0.5 * r * np.sin(2 * ph)], axis=1)
        dp = np.stack([r * np.cos(ph), r * np.cos(2 * ph)], axis=1)
        ddp = np.stack([-r * np.sin(ph), -2.0 * r * np.sin(2 * ph)], axis=1)
        dddp = np.stack([-r * np.cos(ph), -4.0 * r * np.cos(2 * ph)], axis=1)
    out[:, 0:2] = c[:2] + p
    out[:, 2] = c[2]
    out[:, 3:5] = dp * dph[:, None]
    out[:, 6:8] = ddp * dph[:, None] ** 2 + dp * ddph[:, None]
    _tangent_heading(dp, ddp, dddp, dph, ddph, out)
    return out


def _tangent_heading(dp: np.ndarray, ddp: np.ndarray, dddp: np.ndarray, dph: np.ndarray,
                     ddph: np.ndarray, out: np.ndarray) -> None:
    """Heading columns of a path ``p(phase)`` from its first three phase derivatives
    ``(T, 2)`` each (the first must not vanish), the phase rate and acceleration ``(T,)``.
    With ``c = x1 y2 - y1 x2`` and ``n = x1^2 + y1^2`` (``xk`` the k-th derivative)::

        h = atan2(y1, x1),  dh/dph = c / n,
        d2h/dph2 = ((x1 y3 - y1 x3) n - 2 c (x1 x2 + y1 y2)) / n^2
    """
    x1, y1, x2, y2, x3, y3 = dp[:, 0], dp[:, 1], ddp[:, 0], ddp[:, 1], dddp[:, 0], dddp[:, 1]
    n = x1 * x1 + y1 * y1
    c = x1 * y2 - y1 * x2
    h1 = c / n
    h2 = ((x1 * y3 - y1 * x3) * n - 2.0 * c * (x1 * x2 + y1 * y2)) / (n * n)
    out[:, T_HEADING] = np.arctan2(y1, x1)
    out[:, T_HEADING + 1] = h1 * dph
    out[:, T_HEADING + 2] = h2 * dph**2 + h1 * ddph


_VERTICAL = 1e-6  # a unit direction with less horizontal part than this is vertical


class WaypointBlends(NamedTuple):
    """A waypoint path's corner blends, one per waypoint (``B`` of them).

    Attributes:
        points_m: ``(B, 3)`` the waypoints [m], consecutive repeats dropped.
        dv_mps: ``(B, 3)`` the velocity change at each waypoint, ``v_k - v_{k-1}`` [m/s].
        centre_s: ``(B,)`` the nominal time ``T_k`` the path reaches each waypoint [s].
        duration_s: ``(B,)`` each blend's duration ``Tb_k`` [s]; 0 where the velocity
            does not change (a straight-through waypoint).
        heading_rad: ``(B - 1,)`` each segment's horizontal direction [rad]; nan where
            the segment is vertical.
    """

    points_m: np.ndarray
    dv_mps: np.ndarray
    centre_s: np.ndarray
    duration_s: np.ndarray
    heading_rad: np.ndarray

    @property
    def end_s(self) -> float:
        """When the last blend to end does, and the path is at rest [s]."""
        return float(np.max(self.centre_s + 0.5 * self.duration_s))


def waypoint_blends(traj: Trajectory) -> WaypointBlends:
    """The blend schedule of a waypoint path (see :func:`_waypoints` for the equations)."""
    pts = np.asarray(traj.waypoints_m, dtype=np.float64).reshape(-1, 3)
    # A repeated point has no direction to fly in: drop it.
    step = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    pts = pts[np.concatenate([[True], step > 1e-9])]
    seg = np.diff(pts, axis=0)
    length = np.linalg.norm(seg, axis=1)
    unit = seg / length[:, None]
    rest = np.zeros((1, 3))
    dv = np.diff(np.concatenate([rest, traj.speed_mps * unit, rest]), axis=0)
    ndv = np.linalg.norm(dv, axis=1)
    straight = ndv <= 1e-12 * traj.speed_mps  # collinear segments: nothing to blend
    dv[straight] = 0.0
    dur = np.where(straight, 0.0, 1.5 * ndv / traj.accel_mps2)
    centre = np.concatenate([[0.0], np.cumsum(length / traj.speed_mps)])
    # The first blend, from rest, begins at start_s (or, where blends overlap, whichever
    # begins first: nothing may move before start_s).
    centre += traj.start_s - np.min(centre - 0.5 * dur)
    horiz = np.hypot(unit[:, 0], unit[:, 1])
    heading = np.where(horiz >= _VERTICAL, np.arctan2(unit[:, 1], unit[:, 0]), np.nan)
    return WaypointBlends(pts, dv, centre, dur, heading)


def _wrap(a: np.ndarray | float) -> np.ndarray:
    """Angles [rad] wrapped into [-pi, pi)."""
    return np.mod(np.asarray(a) + np.pi, 2.0 * np.pi) - np.pi


def _waypoints(traj: Trajectory, t: np.ndarray, out: np.ndarray) -> np.ndarray:
    """Fill ``out (T, N_TRAJ)`` for a waypoint path at times ``t (T,)`` [s].

    The waypoints ``p_0 .. p_K`` are joined by segments ``k`` (length ``L_k``, unit
    direction ``u_k``) flown at ``v_k = speed u_k``, at rest before and after
    (``v_{-1} = v_K = 0``). Each waypoint's velocity change is a smoothstep blend
    centred on the nominal time ``T_k`` the path reaches it::

        s(x) = 3x^2 - 2x^3 on [0, 1] (0 below, 1 above),  S(x) = int_0^x s
             = 0, x^3 - x^4/2, x - 1/2  (x < 0, 0 <= x <= 1, x > 1)
        dv_k = v_k - v_{k-1},  Tb_k = 1.5 |dv_k| / accel,  x_k = (t - T_k) / Tb_k + 1/2
        T_{k+1} = T_k + L_k / speed,  min_k (T_k - Tb_k / 2) = start_s

        p = p_0 + sum_k dv_k Tb_k S(x_k),   v = sum_k dv_k s(x_k),
        a = sum_k dv_k s'(x_k) / Tb_k,      j = sum_k dv_k s''(x_k) / Tb_k^2

    so ``v`` and ``a`` are continuous and the jerk ``j`` is bounded (it steps at blend
    ends). Since ``sum dv_k = 0`` and ``-sum dv_k T_k = sum v_k L_k / speed``, the path
    ends exactly at ``p_K``, at rest, once the last blend is over; nothing moves before
    ``start_s`` (the first blend, from rest, begins then: ``T_0 = start_s + Tb_0 / 2``).
    A smoothstep's peak acceleration is ``1.5 |dv| / Tb = accel``, so ``|a| <= accel``
    wherever blends don't overlap; at a non-overlapping corner the path passes waypoint
    ``k`` at ``3/32 |dv_k| Tb_k`` (at ``T_k``), and its speed never exceeds ``speed``.

    Blends overlap where ``(Tb_k + Tb_{k+1}) / 2 > L_k / speed`` (short segments, sharp
    corners at speed). The schedule is not adapted: ``v`` and ``a`` stay continuous and
    the end point exact, but ``|a|`` may reach ``m accel`` where ``m`` blends overlap,
    the corners are cut further (a short segment may be all but skipped, or a reversal
    overshoot its waypoint) and a later blend may begin before the first one (the whole
    schedule is then shifted so that the earliest begins at ``start_s``).

    The heading is the segments' direction, turned from one segment's to the next at
    most at ``turn_rate_dps`` (:func:`_segment_heading`): a formation whose offsets turn
    with it (the path frame) must swing its outer slots round every corner, and the
    velocity's own direction turns there as fast as the blend does (a 90 deg corner at
    1.5 m/s and 1.5 m/s^2 turns at up to 50 deg/s).
    """
    b = waypoint_blends(traj)
    on = b.duration_s > 0
    dv, tb = b.dv_mps[on], b.duration_s[on]
    x = (t[:, None] - (b.centre_s[on] - 0.5 * tb)) / tb  # (T, blends)
    xc = np.clip(x, 0.0, 1.0)
    inside = (x >= 0.0) & (x < 1.0)
    big_s = np.where(x > 1.0, x - 0.5, xc**3 - 0.5 * xc**4)
    s = xc * xc * (3.0 - 2.0 * xc)
    ds = np.where(inside, 6.0 * xc * (1.0 - xc), 0.0)
    dds = np.where(inside, 6.0 - 12.0 * xc, 0.0)
    p = b.points_m[0] + (big_s * tb) @ dv
    v = s @ dv
    a = (ds / tb) @ dv
    j = (dds / tb**2) @ dv
    # Once at rest, exactly at rest at the last point (the sums cancel only to rounding).
    done = t >= b.end_s
    p[done] = b.points_m[-1]
    v[done] = a[done] = j[done] = 0.0
    out[:, 0:3], out[:, 3:6], out[:, 6:9] = p, v, a
    heading = _segment_heading(b, traj.yaw_rad, np.radians(traj.turn_rate_dps), t)
    out[:, T_HEADING], out[:, T_HEADING + 1], out[:, T_HEADING + 2] = heading
    return out


def _segment_heading(b: WaypointBlends, yaw_rad: float, rate_max: float,
                     t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The heading [rad], its rate [rad/s] and acceleration [rad/s^2] at times ``t (T,)``:
    that of the segments with a horizontal part (the first before the start, the last
    after the end; ``yaw_rad`` if none has one), turned from each to the next (the
    shorter way) with a smootherstep ``q = 10x^3 - 15x^4 + 6x^5``, so h, h' and h''
    are continuous.

    Between adjacent segments the turn is centred on the corner's nominal time and
    lasts the corner's blend, or longer where that would turn faster than ``rate_max``
    [rad/s] (a smootherstep's peak rate is ``1.875 turn / span``). Across a run of
    vertical segments it spans the time the horizontal velocity is zero (the end of the
    blend into the run to the start of the blend out of it), widened about its middle
    likewise. A turn starts no earlier than the path (``start_s``) and the previous
    turn's end, so the heading may lag the segments but never turns faster than
    ``rate_max``. A reversal turns by +180 deg.
    """
    hz = np.flatnonzero(~np.isnan(b.heading_rad))
    h = np.full(t.shape, yaw_rad if hz.size == 0 else b.heading_rad[hz[0]])
    h1, h2 = np.zeros_like(t), np.zeros_like(t)
    free = b.centre_s[0] - 0.5 * b.duration_s[0]  # when the heading may next turn [s]
    for k, m in itertools.pairwise(hz):
        turn = float(_wrap(b.heading_rad[m] - b.heading_rad[k]))
        if turn == 0.0:
            continue
        if turn == -np.pi:  # a reversal: either way round, the same one every time
            turn = np.pi
        if m == k + 1:  # a corner: its blend
            t0 = b.centre_s[m] - 0.5 * b.duration_s[m]
            t1 = b.centre_s[m] + 0.5 * b.duration_s[m]
        else:  # a vertical run: while the horizontal velocity is zero
            t0 = b.centre_s[k + 1] + 0.5 * b.duration_s[k + 1]
            t1 = b.centre_s[m] - 0.5 * b.duration_s[m]
        span = max(t1 - t0, 1.875 * abs(turn) / rate_max)
        # Widened about its middle, but never before the path starts nor before the
        # previous turn ends: turns that would overlap queue, so the limit holds.
        t0 = max(0.5 * (t0 + t1 - span), free)
        t1 = free = t0 + span
        x = np.clip((t - t0) / span, 0.0, 1.0)
        inside = (t > t0) & (t < t1)
        h += turn * x**3 * (10.0 - 15.0 * x + 6.0 * x * x)
        h1 += np.where(inside, turn * 30.0 * x * x * (1.0 - x) ** 2 / span, 0.0)
        h2 += np.where(inside, turn * 60.0 * x * (1.0 - x) * (1.0 - 2.0 * x) / span**2, 0.0)
    return _wrap(h), h1, h2
