"""Performance metrics on logged time series: pure functions of arrays.

Conventions: ``t (T,)`` in seconds; a window ``(t0, t1)`` keeps samples with
``t0 <= t < t1``.
"""

from __future__ import annotations

import numpy as np


def _window(t: np.ndarray, window: tuple[float, float] | None) -> np.ndarray:
    if window is None:
        return np.ones(t.shape, dtype=bool)
    return (t >= window[0]) & (t < window[1])


def settling_time(t: np.ndarray, y: np.ndarray, target: float, start: float | None = None,
                  band: float = 0.02, window: tuple[float, float] | None = None) -> float:
    """Time after the window's start at which ``y`` last enters, and then stays in, the band
    ``|y - target| <= band |target - start|`` (2 % of the step by default).

    Args:
        t: times ``(T,)`` [s]; y: the signal ``(T,)``.
        target: final value; start: initial value (default ``y`` at the first sample).
        band: relative half-width of the band.
        window: only this part is examined; the signal must be inside the band at its end.

    Returns:
        Seconds, 0.0 if never outside, NaN if it has not settled by the window's end.
    """
    keep = _window(t, window)
    tw, yw = t[keep], y[keep]
    if tw.size == 0:
        return float("nan")
    y0 = yw[0] if start is None else start
    tol = band * abs(target - y0)
    outside = np.abs(yw - target) > tol
    if outside[-1]:
        return float("nan")
    if not outside.any():
        return 0.0
    last = np.flatnonzero(outside)[-1]
    return float(tw[last + 1] - tw[0])


def overshoot_pct(y: np.ndarray, target: float, start: float) -> float:
    """Largest excursion past ``target`` in the direction of the step, in % of the step."""
    step = target - start
    if step == 0:
        return 0.0
    beyond = (np.asarray(y) - target) * np.sign(step)
    return float(max(beyond.max(), 0.0) / abs(step) * 100.0)


def peak_abs(t: np.ndarray, y: np.ndarray, window: tuple[float, float] | None = None) -> float:
    """``max |y|`` over the window."""
    keep = _window(t, window)
    return float(np.abs(y[keep]).max()) if keep.any() else float("nan")


def rms(t: np.ndarray, e: np.ndarray, window: tuple[float, float] | None = None) -> float:
    """Root mean square of ``e`` over the window (all trailing axes pooled)."""
    keep = _window(t, window)
    return float(np.sqrt(np.mean(np.square(e[keep])))) if keep.any() else float("nan")


def error_norm(position: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Euclidean position error ``(..., 3) -> (...)`` [m]."""
    return np.linalg.norm(np.asarray(position) - np.asarray(reference), axis=-1)


def formation_error(positions: np.ndarray, offsets: np.ndarray, leader: np.ndarray,
                    ) -> np.ndarray:
    """How far each drone is from its slot relative to the leader's ACTUAL position.

    Args:
        positions: ``(T, N, 3)`` [m].
        offsets: ``(T, N, 3)`` or ``(N, 3)`` each drone's formation offset in the world
            at each sample [m] (see :func:`swarm.formation.slots.world_offsets`).
        leader: ``(T,)`` the leader's index at each sample.

    Returns:
        ``(T, N)`` [m] (zero for the leader).
    """
    offsets = np.broadcast_to(offsets, positions.shape)
    k = np.arange(positions.shape[0])
    lead = np.asarray(leader, dtype=np.int64)
    slot = positions[k, lead][:, None, :] + offsets - offsets[k, lead][:, None, :]
    return error_norm(positions, slot)


def swarm_rms(err: np.ndarray) -> np.ndarray:
    """``(T, N) -> (T,)``: root mean square over drones at each instant."""
    return np.sqrt(np.mean(np.square(err), axis=1))


def separation(t: np.ndarray, positions: np.ndarray, alive: np.ndarray,
               min_separation_m: float) -> dict:
    """How close the drones came to each other over the whole run (take-off included).

    Args:
        t: sample times ``(T,)`` [s], evenly spaced; positions: ``(T, N, 3)`` [m].
        alive: ``(T, N)``: a pair counts at a sample only where both drones are alive.
        min_separation_m: closer than this, a pair is too close.

    Returns:
        ``min_m`` (the closest any two came, None with fewer than two drones), ``pair``
        (their indices) and ``t_s`` (when), ``time_below_s`` (the time any pair was
        closer than ``min_separation_m``, samples times the sample period),
        ``per_pair_m`` (``(N, N)``, NaN on the diagonal and for a pair never alive
        together) and ``per_drone_m`` (``(N,)``, the closest any other came to each).
    """
    n = positions.shape[1]
    per_pair = np.full((n, n), np.inf)
    below = np.zeros(t.shape, dtype=bool)
    best = (np.inf, -1, -1, -1)  # (distance, sample, i, j)
    for i in range(n - 1):  # (one drone against the rest at a time: memory O(T N))
        d = np.linalg.norm(positions[:, i + 1:] - positions[:, i:i + 1], axis=-1)
        d = np.where(alive[:, i:i + 1] & alive[:, i + 1:] & np.isfinite(d), d, np.inf)
        per_pair[i, i + 1:] = per_pair[i + 1:, i] = d.min(axis=0)
        below |= (d < min_separation_m).any(axis=1)
        k, j = np.unravel_index(int(np.argmin(d)), d.shape)
        if d[k, j] < best[0]:
            best = (float(d[k, j]), int(k), i, i + 1 + int(j))
    finite = np.isfinite(per_pair)
    per_drone = np.where(finite.any(axis=1), per_pair.min(axis=1, initial=np.inf), np.nan)
    out: dict = {"min_m": None, "pair": None, "t_s": None, "time_below_s": 0.0,
                 "per_pair_m": np.where(finite, per_pair, np.nan), "per_drone_m": per_drone}
    if best[1] < 0:  # (fewer than two drones, or no two ever alive together)
        return out
    dt = float(t[1] - t[0]) if t.size > 1 else 0.0
    out.update(min_m=best[0], pair=(best[2], best[3]), t_s=float(t[best[1]]),
               time_below_s=float(below.sum() * dt))
    return out
