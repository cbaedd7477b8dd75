"""Margins of every inner loop (roll, pitch, yaw, altitude) at hover, for every kind with a
linearisation, in continuous time and exactly at the sample rate.

The loops are :mod:`swarm.analysis.margins.model`'s (``L = -K_y P``, broken at the plant input),
each in three cases: ``bare`` (as the simulator flies it), ``delay`` (an input delay,
default one sample) and ``delay_motor`` (that and a first-order motor lag). Per loop,
all from python-control:

- ``gm_db``, ``pm_deg`` and their crossovers: :func:`control.stability_margins` (the
  smallest of each; a gain margin below 0 dB is a gain *reduction* margin);
- ``dm``, ``dgm_db``, ``dpm_deg``: the balanced (skew 0) disk margin,
  :func:`control.disk_margins`. Since ``S + T = 1``, ``S - 1/2 = (S - T)/2`` and
  ``alpha = 1 / max_w |(S - T)/2|``: every gain in ``[(2 - alpha)/(2 + alpha),
  (2 + alpha)/(2 - alpha)]`` together with every phase within ``+-2 atan(alpha/2)`` keeps
  the loop stable, so ``dgm_db <= gm_db`` and ``dpm_deg <= pm_deg``;
- ``ms_db``, ``mt_db``: the peaks of ``|S| = |1/(1 + L)|`` and ``|T| = |L/(1 + L)|``
  on a grid up to ``1e5`` rad/s (continuous, with the limit ``w -> inf``) or up to the
  Nyquist frequency ``pi/T`` (discrete), each refined around its grid maximum;
- ``stable`` and ``pole_rate_1_s``, the slowest closed-loop pole's real part (discrete:
  ``ln |z| / T``). Margins of an unstable loop mean nothing; the table says UNSTABLE.

Kinds: ``ladrc``, ``pd``, ``smc`` (inside its boundary layer), ``backstepping`` (on the
nominal model). ``adaptive_ladrc``, ``scheduled_ladrc`` and ``mpc`` fly LADRC's inner
loops at hover (:data:`swarm.analysis.margins.model.SAME_AS` says how far): the JSON names them
under ``same_as`` and repeats no figures.

``--json`` nests ``channel -> kind -> model -> case -> figures``:
``{"roll": {"ladrc": {"gains": {...}, "continuous": {"bare": {"gm_db": ...}, "delay":
...}, "discrete": {...}}, "pd": ...}, "pitch": ..., "yaw": ..., "z": ...}``, beside the
settings and ``paper_roll``, the roll block of :func:`swarm.analysis.margins.roll.roll_margins`.
"""

from __future__ import annotations

import math
import textwrap
import warnings
from typing import NamedTuple

import control as ct
import numpy as np
from scipy.optimize import minimize_scalar

from swarm.analysis.margins.model import (
    CHANNELS,
    LINEAR_KINDS,
    SAME_AS,
    channel_plant,
    controller_model,
    open_loop,
    plant_model,
)
from swarm.analysis.margins.roll import db, ms_lower_bound_db
from swarm.control.config import ControllerConfig
from swarm.model.dynamics import Vehicle

CASES = ("bare", "delay", "delay_motor")
MODELS = ("continuous", "discrete")
W_MIN, W_MAX = 1e-2, 1e5  # the frequency grid [rad/s] (discrete: up to pi/T)
N_GRID = 3000  # points of the peaks' grid (then refined)
N_DISK = 300  # of those, for ct.disk_margins (with the refined peak of |S - 1/2|)


class Loop(NamedTuple):
    """One case of one loop."""

    open: ct.StateSpace  # L = -K_y P, SISO
    plant_y: ct.StateSpace  # P's u -> y part (for the gang of four)


def grid(dt: float | None) -> np.ndarray:
    """Frequencies [rad/s]: continuous to :data:`W_MAX`, discrete to just below pi/T."""
    top = W_MAX if dt is None else math.pi / dt * (1 - 1e-9)
    return np.logspace(math.log10(W_MIN), math.log10(top), N_GRID)


def response(loop: ct.StateSpace, w: np.ndarray) -> np.ndarray:
    """``L(j w)`` (continuous) or ``L(e^{j w T})`` (discrete) at ``w (n,)`` [rad/s], SISO:
    ``C (x I - A)^-1 B + D``, all frequencies in one batched solve (what
    :func:`control.frequency_response` gives, point by point)."""
    x = 1j * w if ct.isctime(loop) else np.exp(1j * w * float(loop.dt))
    a, b = np.asarray(loop.A), np.asarray(loop.B)
    if a.shape[0] == 0:
        return np.full(w.shape, complex(np.squeeze(loop.D)))
    m = x[:, None, None] * np.eye(a.shape[0]) - a
    sol = np.linalg.solve(m, np.broadcast_to(b, (len(w), *b.shape)))
    return (np.asarray(loop.C) @ sol)[:, 0, 0] + complex(np.squeeze(loop.D))


def _peak(f, w: np.ndarray) -> tuple[float, float]:
    """``(max, argmax)`` of ``f(w) (n,)`` over the grid, refined between its neighbours."""
    vals = f(w)
    i = int(np.argmax(vals))
    if 0 < i < len(w) - 1:
        r = minimize_scalar(lambda lw: -float(f(np.array([10.0**lw]))[0]),
                            bounds=(math.log10(w[i - 1]), math.log10(w[i + 1])),
                            method="bounded", options={"xatol": 1e-10})
        if -r.fun > vals[i]:
            return float(-r.fun), float(10.0**r.x)
    return float(vals[i]), float(w[i])


def loop_figures(loop: ct.StateSpace) -> dict[str, float | bool]:
    """The module docstring's figures of one open loop ``L`` (continuous or discrete)."""
    dt = None if ct.isctime(loop) else float(loop.dt)
    poles = ct.poles(ct.feedback(loop, 1))
    if dt is None:
        rate = float(poles.real.max())
    else:
        rate = math.log(max(float(np.abs(poles).max()), 1e-300)) / dt
    with warnings.catch_warnings():
        # A discrete loop with poles near z = 1 makes python-control fall back from its
        # polynomial method to interpolated frequency data (and scipy warn about the
        # polynomial's conditioning): the figures are the fallback's.
        warnings.simplefilter("ignore")
        gm, pm, _, wpc, wgc, _ = ct.stability_margins(loop)
    w = grid(dt)

    def s_mag(x: np.ndarray) -> np.ndarray:
        return 1.0 / np.abs(1.0 + response(loop, x))

    def t_mag(x: np.ndarray) -> np.ndarray:
        lj = response(loop, x)
        return np.abs(lj / (1.0 + lj))

    ms, w_ms = _peak(s_mag, w)
    mt, w_mt = _peak(t_mag, w)
    _, w_dm = _peak(lambda x: np.abs(1.0 / (1.0 + response(loop, x)) - 0.5), w)
    if dt is None:  # sup over w includes w -> inf: S -> 1 / (1 + D)
        d_inf = float(np.squeeze(loop.D))
        ms = max(ms, 1.0 / abs(1.0 + d_inf))
        mt = max(mt, abs(d_inf / (1.0 + d_inf)))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # (an integrator: L(0) infinite)
        l0 = complex(np.squeeze(ct.dcgain(loop)))
    if not np.isfinite(l0):  # ... and w -> 0, where an integrator makes T -> 1
        mt = max(mt, 1.0)
    extra = [w_ms, w_mt, w_dm] + ([1e12] if dt is None else [])  # (continuous: w -> inf)
    dm, dgm, dpm = ct.disk_margins(loop, np.sort(np.append(w[:: N_GRID // N_DISK], extra)))
    gm_db = db(gm) if np.isfinite(gm) else math.inf
    return {"gm_db": gm_db, "pm_deg": float(pm), "w_pc_rad_s": float(wpc),
            "w_gc_rad_s": float(wgc), "dm": float(dm), "dgm_db": float(dgm),
            "dpm_deg": float(dpm), "ms_db": db(ms), "w_ms_rad_s": w_ms, "mt_db": db(mt),
            "w_mt_rad_s": w_mt, "ms_bound_db": ms_lower_bound_db(gm_db),
            "stable": bool(rate < 0), "pole_rate_1_s": rate}


def inner_loops(cfg: ControllerConfig, vehicle: Vehicle, dt: float, delay_s: float,
                motor_tau_s: float, channels: tuple[str, ...] = CHANNELS,
                kinds: tuple[str, ...] = LINEAR_KINDS) -> dict:
    """``{channel: {kind: {model: {case: Loop}}}}`` (models :data:`MODELS`, cases
    :data:`CASES`); ``delay_s``, ``motor_tau_s`` [s] for the cases that have them."""
    out: dict = {}
    for ch in channels:
        p = channel_plant(vehicle, ch)  # type: ignore[arg-type]
        out[ch] = {}
        for kind in kinds:
            out[ch][kind] = {}
            for model, h in zip(MODELS, (None, dt), strict=True):
                ctrl = controller_model(cfg, kind, ch, vehicle, h)  # type: ignore[arg-type]
                plants = (plant_model(p, h), plant_model(p, h, delay_s),
                          plant_model(p, h, delay_s, motor_tau_s))
                out[ch][kind][model] = {case: Loop(open_loop(ctrl, q), q[0, 0])
                                        for case, q in zip(CASES, plants, strict=True)}
    return out


def inner_margins(cfg: ControllerConfig, vehicle: Vehicle, dt: float,
                  delay_s: float | None = None, motor_tau_s: float = 0.02,
                  channels: tuple[str, ...] = CHANNELS,
                  kinds: tuple[str, ...] = LINEAR_KINDS) -> dict:
    """Every loop's figures, with the gains they were computed for: the ``swarm margins
    --json`` object less its ``paper_roll`` (``delay_s`` None: one sample)."""
    delay = dt if delay_s is None else delay_s
    if motor_tau_s <= 0:
        raise ValueError(f"motor_tau_s: must be > 0, got {motor_tau_s}")
    loops = inner_loops(cfg, vehicle, dt, delay, motor_tau_s, channels, kinds)
    res: dict = {"dt_s": dt, "delay_s": delay, "motor_tau_s": motor_tau_s,
                 "cases": list(CASES), "models": list(MODELS),
                 "same_as": {k: {"kind": v[0], "why": v[1]} for k, v in SAME_AS.items()}}
    for ch, by_kind in loops.items():
        res[ch] = {}
        for kind, by_model in by_kind.items():
            gains = controller_model(cfg, kind, ch, vehicle, None).gains
            res[ch][kind] = {"gains": gains} | {
                model: {case: loop_figures(lp.open) for case, lp in cases.items()}
                for model, cases in by_model.items()}
    return res


def _cell(f: dict) -> str:
    if not f["stable"]:
        return f"{'UNSTABLE (pole ' + format(f['pole_rate_1_s'], '+.1f') + ' 1/s)':>37}"
    vals = [f["gm_db"], f["pm_deg"], f["dm"], f["ms_db"], f["mt_db"]]
    return "".join(format(math.inf if v is None else v, s)
                   for v, s in zip(vals, (">7.1f", ">8.1f", ">7.2f", ">7.2f", ">8.2f"),
                                   strict=True))


def inner_table(res: dict) -> str:
    """The text table of :func:`inner_margins`'s result (or of its JSON, null = inf)."""
    head = f"{'GM[dB]':>7}{'PM[deg]':>8}{'DM':>7}{'Ms[dB]':>7}{'Mt[dB]':>8}"
    lines = [f"Inner loops at hover, broken at the plant input: dt = {res['dt_s'] * 1e3:g} ms; "
             f"delay = {res['delay_s'] * 1e3:g} ms, motor lag = {res['motor_tau_s'] * 1e3:g} ms",
             f"{'':29}{'continuous':^37} | {'discrete (as simulated)':^37}",
             f"{'kind / case':29}{head} | {head}"]
    for ch in CHANNELS:
        if ch not in res:
            continue
        lines.append(ch)
        for kind, by_model in res[ch].items():
            for case in CASES:
                cells = " | ".join(_cell(by_model[m][case]) for m in MODELS)
                lines.append(f"{'  ' + kind + ' / ' + case:29}{cells}")
    lines.append("DM: balanced disk margin alpha (gains (2-a)/(2+a)..(2+a)/(2-a) and phases "
                 "+-2 atan(a/2) at once)")
    lines.extend(textwrap.fill(f"{k}: as {v['kind']}, {v['why']}", width=100,
                               subsequent_indent="  ") for k, v in res["same_as"].items())
    return "\n".join(lines)
