"""The sweep: every ``(omega_o, omega_c)`` of a grid flown on the same random trials, the
score, the good region's ``omega_o / omega_c`` range beside the paper's Table 4, a
held-out re-evaluation and the robustness figures.

**Score** of a grid point (lower is better), from its ``K`` trials::

    J = mean(ts) / T_ref + mean(os) / 5 % + mean(effort) / E_ref

with ``ts`` the settling time (a failed trial counts as the whole step window), ``os``
the overshoot [%], ``T_ref = 5.83 / wc_s`` the 2 % settling time of the critically
damped loop ``wc_s^2 / (s + wc_s)^2`` and ``E_ref = |step| wc_s^2 / b0`` the torque (or
thrust) the first sample asks, both for ``wc_s`` the scenario's own controller
bandwidth of the channel. Only points with no failed trial and a nominal phase margin of
at least ``pm_min_deg`` (30 deg by default: :data:`PM_MIN_DEG`) are eligible; the best
point is the eligible one of least ``J``. The **good region** is the eligible points
within 10 % of the best ``J``; its ``omega_o / omega_c`` range is our Table 4 row.

**Phase margin** (:func:`phase_margin_deg`): the continuous LADRC loop (LESO + law as a
linear controller, as :mod:`swarm.analysis.margins.roll` derives it) on the linearised channel
``b / (s^2 + a s)`` (``a`` the linear drag's damping), with one sample of delay (3rd
order Pade), broken at the plant input. The heat map uses the nominal plant; the
robustness table the plant and ``b0`` of each draw.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Sequence
from dataclasses import replace

import control as ct
import numpy as np

from swarm.analysis.tune.executors import Executor, Progress, run_jobs
from swarm.analysis.tune.trials import (
    CHANNEL_INDEX,
    CHANNELS,
    DISTRIBUTIONS,
    LADRC_FIELD,
    N_DRAW,
    Channel,
    Errors,
    Job,
    nominal_b0,
    run_job,
    step_of,
    trial_scenario,
)
from swarm.scenario import Scenario

# The paper's Table 4: omega_o [rad/s], omega_c [rad/s], ratio omega_o / omega_c.
PAPER_TABLE4 = {"z": {"omega_o": (8, 12), "omega_c": (2, 4), "ratio": (3.0, 4.0)},
                "yaw": {"omega_o": (40, 50), "omega_c": (15, 20), "ratio": (2.5, 3.0)},
                "pitch": {"omega_o": (80, 100), "omega_c": (25, 35), "ratio": (2.8, 3.2)},
                "roll": {"omega_o": (80, 100), "omega_c": (25, 35), "ratio": (2.8, 3.2)}}
OS_REF_PCT = 5.0  # overshoot scale of the score [%] (the paper's LADRC: 5-10 %)
SETTLE_X = 5.83  # (1 + x) exp(-x) = 0.02: 2 % settling of a double pole at -wc, x = wc ts
GOOD_TOL = 0.10  # the good region: within 10 % of the best score
# Eligibility: nominal phase margin at least this [deg]. Not ArduPilot's 50: the LADRC
# loop itself has only about 35 deg at omega_o = 3 omega_c (38 without the sample delay),
# so 45 or 50 would rule out the paper's own gains and most of its Table 4.
PM_MIN_DEG = 30.0
HELDOUT_TOP = 3  # the best points re-evaluated on fresh draws


def parse_grid(text: str, flag: str = "--wo") -> np.ndarray:
    """``"lo:hi:n"`` -> ``n`` evenly spaced values from ``lo`` to ``hi`` (``"v"``: one)."""
    parts = text.split(":")
    try:
        if len(parts) == 1:
            return np.array([float(parts[0])])
        if len(parts) != 3:
            raise ValueError
        lo, hi, n = float(parts[0]), float(parts[1]), int(parts[2])
    except ValueError:
        raise ValueError(f"{flag}: expected lo:hi:n (e.g. 60:120:13), got {text!r}") from None
    if n < 1 or not 0 < lo <= hi or (n == 1 and lo != hi):
        raise ValueError(f"{flag}: need 0 < lo <= hi and n >= 1 (n = 1: lo = hi), got {text!r}")
    return np.linspace(lo, hi, n)


def plant_of(s: Scenario, channel: Channel, draw: np.ndarray | None = None
             ) -> tuple[float, float]:
    """``(b, a)`` of the linearised channel ``b / (s^2 + a s)`` at hover: the true plant
    of a draw (a row of :attr:`Errors.array`), or the model's."""
    v = s.vehicle
    mass_s, inertia_s = (1.0, 1.0) if draw is None else (float(draw[0]), float(draw[1]))
    drag = np.asarray(v.drag) * (1.0 if draw is None else np.asarray(draw[2:8]))
    if channel == "z":
        m = v.mass_kg * mass_s
        return 1.0 / m, float(drag[5]) / m
    c = CHANNEL_INDEX[channel] - 1  # theta, phi, psi: Ix, Iy, Iz and K1, K2, K3
    inertia = v.inertia_kg_m2[c] * inertia_s
    return 1.0 / inertia, v.arm_m * float(drag[c]) / inertia


def phase_margin_deg(wo: float, wc: float, b0: float, b: float, a: float, dt: float) -> float:
    """Phase margin [deg] of the continuous LADRC loop with one sample of delay (module
    docstring); NaN when the closed loop is unstable (no margin means anything)."""
    am = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
    lg = np.array([[3 * wo], [3 * wo**2], [wo**3]])
    cm = np.array([[1.0, 0.0, 0.0]])
    bm = np.array([[0.0], [b0], [0.0]])
    k = np.array([[wc**2, 2 * wc, 1.0]]) / b0
    ctrl = ct.ss2tf(ct.ss(am - lg @ cm - bm @ k, lg, k, 0.0))
    loop = ctrl * ct.tf([b], [1.0, a, 0.0]) * ct.tf(*ct.pade(dt, 3))
    if np.any(ct.poles(ct.feedback(loop, 1)).real >= 0):
        return math.nan
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        _, pm, _, _ = ct.margin(loop)
    return float(pm) if np.isfinite(pm) else math.inf


def warm_up(trial: Scenario, channel: Channel, point: np.ndarray, draw: np.ndarray) -> None:
    """Compile every kernel a trial uses by flying one shortened trial (one exchange
    period) here."""
    short = replace(trial, duration_s=trial.comm_every * trial.dt_s)
    run_job(Job(short, channel, point[None], draw[None]))


def _jobs(trial: Scenario, channel: Channel, gains: np.ndarray, draws: np.ndarray,
          batch: int) -> list[Job]:
    """Trials ``(gains[i], draws[i])`` in batches of ``batch``, in order."""
    return [Job(trial, channel, gains[k:k + batch], draws[k:k + batch])
            for k in range(0, len(gains), batch)]


def evaluate(trial: Scenario, channel: Channel, points: np.ndarray, errors: Errors,
             workers: int, executor: Executor, scheduler: str | None, batch: int,
             what: str, quiet: bool) -> np.ndarray:
    """``(P, K, N_METRICS)``: every point ``(wo, wc)`` of ``points (P, 2)`` on every
    draw of ``errors`` (common random numbers: draw ``k`` is the same for all)."""
    k = len(errors)
    gains = np.repeat(points, k, axis=0)
    draws = np.tile(errors.array, (len(points), 1))
    assert draws.shape[1] == N_DRAW
    if executor == "local":  # (every worker gets work; a trial's result is the same in any batch)
        batch = max(1, min(batch, -(-len(gains) // max(workers, 1))))
    jobs = _jobs(trial, channel, gains, draws, batch)
    if executor == "local":  # compiled here once: the workers load it from the cache
        warm_up(trial, channel, points[0], errors.array[0])
    bar = Progress(len(jobs), what, quiet)
    try:
        out = run_jobs(jobs, workers, executor, scheduler, bar)
    finally:
        bar.close()
    return np.concatenate(out).reshape(len(points), k, -1)


def summarise(m: np.ndarray, window_s: float, t_ref: float, e_ref: float) -> dict:
    """Per-point figures from ``m (P, K, N_METRICS)``: arrays ``(P,)``."""
    ts, os_, effort, failed = m[..., 0], m[..., 1], m[..., 2], m[..., 3]
    ts_fill = np.where(np.isnan(ts), window_s, ts)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # (a point whose trials all crash)
        out = {"settling_mean_s": ts_fill.mean(axis=1),
               "settling_median_s": np.nanmedian(ts, axis=1),
               "overshoot_mean_pct": np.nanmean(os_, axis=1),
               "effort_mean": np.nanmean(effort, axis=1),
               "failure_rate": failed.mean(axis=1)}
    out["score"] = (out["settling_mean_s"] / t_ref + out["overshoot_mean_pct"] / OS_REF_PCT
                    + out["effort_mean"] / e_ref)
    return out


def tune(base: Scenario, channel: Channel, wo: Sequence[float] | np.ndarray,
         wc: Sequence[float] | np.ndarray,
         trials: int = 16, seed: int = 0, workers: int = 1, executor: Executor = "local",
         scheduler: str | None = None, duration_s: float = 5.0, batch: int = 250,
         robustness: bool = False, pm_min_deg: float = PM_MIN_DEG,
         quiet: bool = False) -> dict:
    """The whole ``swarm tune`` sweep; the ``tune.json`` object (arrays over the grid are
    ``[len(wc)][len(wo)]``: row ``i`` is ``wc[i]``)."""
    if trials < 1:
        raise ValueError(f"--trials: must be >= 1, got {trials}")
    if channel not in CHANNELS:
        raise ValueError(f"--channel: expected one of {', '.join(CHANNELS)}, got {channel!r}")
    if batch < 1:
        raise ValueError(f"--batch: must be >= 1, got {batch}")
    trial = trial_scenario(base, channel, duration_s)
    wo_a, wc_a = np.asarray(wo, dtype=float), np.asarray(wc, dtype=float)
    points = np.array([(o, c) for c in wc_a for o in wo_a])  # row-major: wc rows, wo columns
    tuning, fresh = np.random.SeedSequence(seed).spawn(2)
    errors = Errors.draw(trials, tuning)
    start, target, end = step_of(channel)
    window = end if end is not None else duration_s
    own = getattr(base.controller.ladrc, LADRC_FIELD[channel])
    b0 = nominal_b0(trial, channel)
    t_ref, e_ref = SETTLE_X / own.omega_c, abs(target - start) * own.omega_c**2 / b0
    t0 = time.perf_counter()
    m = evaluate(trial, channel, points, errors, workers, executor, scheduler, batch,
                 f"tune {channel}", quiet)
    wall = time.perf_counter() - t0
    fig = summarise(m, window, t_ref, e_ref)
    b, a = plant_of(trial, channel)
    pm = np.array([phase_margin_deg(o, c, b0, b, a, trial.dt_s) for o, c in points])
    eligible = (fig["failure_rate"] == 0) & (np.nan_to_num(pm, nan=-1.0) >= pm_min_deg)
    score = np.where(eligible, fig["score"], np.inf)
    shape = (len(wc_a), len(wo_a))
    res: dict = {
        "channel": channel, "scenario": base.name, "seed": seed, "trials": trials,
        "trial": {"duration_s": duration_s, "dt_s": trial.dt_s, "step": {
            "start": start, "target": target, "window_s": window},
            "description": trial_description(channel)},
        "distributions": DISTRIBUTIONS,
        "score": {"formula": "mean(ts)/T_ref + mean(os)/5% + mean(effort)/E_ref "
                             "(failed trial: ts = window)",
                  "t_ref_s": t_ref, "e_ref": e_ref, "pm_min_deg": pm_min_deg,
                  "good_tolerance": GOOD_TOL},
        "grid": {"omega_o": wo_a, "omega_c": wc_a},
        "maps": {k: v.reshape(shape) for k, v in fig.items()}
        | {"phase_margin_deg": pm.reshape(shape), "eligible": eligible.reshape(shape)},
        "timing": {"wall_s": wall, "trials_run": len(points) * trials,
                   "trials_per_s": len(points) * trials / wall,
                   "drone_steps_per_s": len(points) * trials * trial.steps / wall,
                   "workers": workers if executor == "local" else None,
                   "executor": executor, "batch": batch},
    }
    if not np.isfinite(score).any():
        res |= {"best": None, "guideline": None, "heldout": None, "robustness": None}
        return res
    best = int(np.argmin(score))
    good = np.flatnonzero(score <= (1 + GOOD_TOL) * score[best])
    ratio = points[good, 0] / points[good, 1]
    res["best"] = _point(points, best, fig, pm) | {"index": [best // shape[1],
                                                              best % shape[1]]}
    res["guideline"] = {
        "ours": {"omega_o": [points[good, 0].min(), points[good, 0].max()],
                 "omega_c": [points[good, 1].min(), points[good, 1].max()],
                 "ratio": [ratio.min(), ratio.max()], "points": len(good)},
        "paper": {k: list(v) for k, v in PAPER_TABLE4[channel].items()}}
    top = [int(i) for i in np.argsort(score, kind="stable")[:HELDOUT_TOP]
           if np.isfinite(score[i])]
    held_pts = np.vstack([points[top], [[own.omega_o, own.omega_c]]])
    held = evaluate(trial, channel, held_pts, Errors.draw(trials, fresh), workers, executor,
                    scheduler, batch, f"held-out {channel}", quiet)
    hf = summarise(held, window, t_ref, e_ref)
    res["heldout"] = [{"omega_o": o, "omega_c": c, "ratio": o / c,
                       "role": "scenario" if k == len(top) else f"rank {k + 1}",
                       "in_sample_score": fig["score"][top[k]] if k < len(top) else None}
                      | {key: v[k] for key, v in hf.items()}
                      for k, (o, c) in enumerate(held_pts)]
    if robustness:
        res["robustness"] = robustness_of(trial, channel, points[best], m[best],
                                          errors.array)
    return res


def _point(points: np.ndarray, i: int, fig: dict, pm: np.ndarray) -> dict:
    return {"omega_o": points[i, 0], "omega_c": points[i, 1],
            "ratio": points[i, 0] / points[i, 1], "phase_margin_deg": pm[i]} | {
        k: v[i] for k, v in fig.items()}


def robustness_of(trial: Scenario, channel: Channel, point: np.ndarray, m: np.ndarray,
                  draws: np.ndarray) -> dict:
    """Worst and 95th-percentile settling time and phase margin of the gains ``point
    (wo, wc)`` over the draws (``m (K, N_METRICS)`` their trials)."""
    b0n = nominal_b0(trial, channel)
    pms = np.array([phase_margin_deg(point[0], point[1], b0n * d[8], *plant_of(trial, channel, d),
                                     trial.dt_s) for d in draws])
    ts = np.where(np.isnan(m[:, 0]), np.inf, m[:, 0])  # not settled: infinitely slow
    pm_w = np.where(np.isnan(pms), -np.inf, pms)  # unstable: no margin at all
    return {"omega_o": point[0], "omega_c": point[1], "draws": len(draws),
            "settling_worst_s": float(ts.max()),
            "settling_p95_s": float(np.percentile(ts, 95)),
            "phase_margin_worst_deg": float(pm_w.min()),
            "phase_margin_p5_deg": float(np.percentile(pm_w, 5)),
            "failure_rate": float(m[:, 3].mean()),
            "note": "over the tuning draws; the margin's 5th percentile is the one 95 % "
                    "of the draws exceed; a failed trial's settling time and an unstable "
                    "loop's margin are null (infinite / none)"}


def trial_description(channel: Channel) -> str:
    start, target, end = step_of(channel)
    what = {"roll": "a roll step (the outer loop's tilt limit, reference 100 m along y)",
            "pitch": "a pitch step (the outer loop's tilt limit, reference 100 m along x)",
            "yaw": "a yaw step at hover", "z": "an altitude step"}[channel]
    win = f"[0, {end:g}) s" if end is not None else "the whole trial"
    return f"{what} from {start:g} to {target:.4g}, metrics over {win}"

