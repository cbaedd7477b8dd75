"""The paper's Table 2, reproduced: our measured values beside the paper's, for every
reading of the disturbance ``d(t)`` (acceleration or force; ``t`` or ``t - 5``).

Every figure printed is computed from the scenario: the simulated metrics, and beside
them, under ``analysis``, the closed forms that explain them (the loops' polynomials,
their poles and settling times, the tilt-limited acceleration ``g tan(tilt_max)``, the
disturbance's peak under each reading). In ``swarm paper --json`` (strict JSON) a
figure that does not exist is ``null``: a settling time of a signal still outside its
band at the window's end (the text table's "not settled").
"""

from __future__ import annotations

import inspect
import math
import textwrap
from collections.abc import Sequence
from dataclasses import replace

import numpy as np
from scipy.linalg import expm
from scipy.optimize import brentq

from swarm.analysis import metrics
from swarm.analysis.report import step_metrics
from swarm.engine.sim import simulate_batch
from swarm.model.wind import paper_signal
from swarm.scenario import Disturbance, Scenario

HEADLINE = "acceleration/t"

# The band Table 2's settling times use: step_metrics takes settling_time's default.
BAND: float = inspect.signature(metrics.settling_time).parameters["band"].default

# Table 2 of the paper: (LADRC, compensated PD).
PAPER = {
    "settling_s.x": (3.2, 2.92),
    "settling_s.y": (3.11, 2.56),
    "settling_s.z": (2.21, 2.47),
    "peak_deg.theta": (1.69, 2.49),
    "peak_deg.phi": (2.92, 4.31),
    "disturbance_rms_m": (0.15, 0.25),
}

ROWS = (
    ("settling_s.x", f"settling time x [s] ({100 * BAND:g} %, before d)"),
    ("settling_s.y", "settling time y [s]"),
    ("settling_s.z", "settling time z [s]"),
    ("peak_deg.theta.manoeuvre", "max |theta| in the step [deg]"),
    ("peak_deg.theta.disturbance", "max |theta| under d [deg]"),
    ("peak_deg.phi.manoeuvre", "max |phi| in the step [deg]"),
    ("peak_deg.phi.disturbance", "max |phi| under d [deg]"),
    ("disturbance_rms_m", "error norm under d, RMS [m]"),
    ("disturbance_max_m", "error norm under d, max [m]"),
)


def step_settling_time(den: Sequence[float], band: float = BAND) -> float:
    """Settling time [s] of the unit step response of ``den[-1] / den(s)`` (unit DC gain):
    the last time ``|1 - y| = band``. Exact up to root finding: ``1 - y(t) = -C e^{At}
    A^-1 B`` in companion form, stepped exactly on a grid, the last exit refined by
    ``brentq``.
    """
    a_n = np.asarray(den, dtype=float) / den[0]
    n = a_n.size - 1
    poles = np.roots(a_n)
    if not np.all(poles.real < 0):
        raise ValueError(f"unstable or marginal polynomial {list(den)}: no settling time")
    a = np.zeros((n, n))
    a[:-1, 1:] = np.eye(n - 1)
    a[-1] = -a_n[:0:-1]  # x_n' = -a_n x_1 - ... - a_1 x_n + u
    b = np.zeros(n)
    b[-1] = 1.0
    c = np.zeros(n)
    c[0] = a_n[-1]  # y = a_n x_1: unit DC gain
    e0 = np.linalg.solve(a, b)

    def excess(t: float) -> float:  # |1 - y(t)| - band
        return abs(c @ expm(a * t) @ e0) - band

    # e^-40 (times any polynomial factor of repeated poles) is far inside any band.
    t_end = 40.0 / float(-poles.real.max())
    # Fine enough for the fastest pole, but no more than 200 000 steps.
    h = max(t_end / 200000, min(t_end / 20000, 0.05 / float(np.abs(poles).max())))
    # On the grid, exactly: e(t + h) = e^{Ah} e(t), e(0) = A^-1 B.
    phi, e = expm(a * h), e0.copy()
    last = -1
    for k in range(int(t_end / h) + 1):
        if abs(c @ e) > band:
            last = k
        e = phi @ e
    if last < 0:
        return 0.0
    return float(brentq(excess, last * h, (last + 1) * h, xtol=1e-12))


def _second_order(kp: float, kd: float) -> dict:
    """``s^2 + kd s + kp``: its poles' real parts [rad/s] (the poles, when overdamped)
    and the settling time of ``kp / (s^2 + kd s + kp)``."""
    poles = np.roots([1.0, kd, kp])
    return {"kp": kp, "kd": kd, "poles_rad_s": sorted(poles.real.tolist(), reverse=True),
            "slow_pole_rad_s": float(poles.real.max()),
            "settling_s": step_settling_time([1.0, kd, kp])}


def disturbance_peak(scenario: Scenario, d: Disturbance) -> float:
    """The largest |acceleration| [m/s^2] reading ``d`` applies while it acts, on the
    simulator's step times (a force reading divides by the mass)."""
    t = np.arange(scenario.steps) * scenario.dt_s
    t = t[t >= d.start_s]
    tau = t - d.start_s if d.time == "shifted" else t
    a = np.abs(d.scale * paper_signal(tau))
    return float(a.max() / (scenario.vehicle.mass_kg if d.unit == "force" else 1.0))


def analysis(scenario: Scenario, start: np.ndarray, target: np.ndarray,
             reads: dict[str, Disturbance]) -> dict:
    """The closed forms and scenario figures the notes quote; ``start`` and ``target``
    are the position ``(3,)`` at t = 0 and the reference's final one [m]."""
    v, c = scenario.vehicle, scenario.controller
    tilt = c.position.tilt_max_deg
    step = np.abs(np.asarray(target) - np.asarray(start))
    return {
        "duration_s": scenario.duration_s, "dt_s": scenario.dt_s,
        "band_pct": 100.0 * BAND,
        "mass_kg": v.mass_kg, "gravity_mps2": v.gravity_mps2,
        "tilt_max_deg": tilt,
        "tilt_limited_accel_mps2": v.gravity_mps2 * math.tan(math.radians(tilt)),
        "yaw_deg": math.degrees(scenario.trajectory.yaw_rad),
        "disturbance_start_s": reads[HEADLINE].start_s,
        "disturbance_axis": reads[HEADLINE].axis,
        "step_m": dict(zip("xyz", step.tolist(), strict=True)),
        "band_m": dict(zip("xyz", (BAND * step).tolist(), strict=True)),
        # What the outer PD asks for at t = 0 on each horizontal axis, before the clamp.
        "initial_demand_mps2": {k: c.position.kp * step[i] for i, k in enumerate("xy")},
        "pd_derivative": c.pd.derivative,
        "outer_pd": _second_order(c.position.kp, c.position.kd),
        "inner_pd": _second_order(c.pd.kp, c.pd.kd),
        "ladrc_z": {"omega_c": c.ladrc.z.omega_c, "omega_o": c.ladrc.z.omega_o,
                    "settling_s": step_settling_time(
                        [1.0, 2.0 * c.ladrc.z.omega_c, c.ladrc.z.omega_c**2])},
        "disturbance_peak_mps2": {name: disturbance_peak(scenario, d)
                                  for name, d in reads.items()},
    }


def notes(a: dict) -> dict[str, str]:
    """Why a row differs from the paper, said once per row, with ``a`` from
    :func:`analysis`."""
    o, p, z = a["outer_pd"], a["inner_pd"], a["ladrc_z"]
    tilt, alim = a["tilt_max_deg"], a["tilt_limited_accel_mps2"]
    ax = a["disturbance_axis"]
    return {
        "settling_s.x": f"x and y are settled by the same outer PD (kp = {o['kp']:g}, "
                        f"kd = {o['kd']:g}) for both controllers; s^2 + {o['kd']:g} s + "
                        f"{o['kp']:g} alone has its slow pole at {o['slow_pole_rad_s']:.3g} "
                        f"rad/s and settles in {o['settling_s']:.3f} s",
        "settling_s.y": f"as x; y starts {a['step_m']['y']:g} m off, x {a['step_m']['x']:g} "
                        f"m: y's {a['band_pct']:g} % band is {a['band_m']['y']:g} m, "
                        f"x's {a['band_m']['x']:g} m",
        "settling_s.z": f"LADRC: (s + {z['omega_c']:g})^2 settles in {z['settling_s']:.3f} s; "
                        f"PD: s^2 + {p['kd']:g} s + {p['kp']:g} has a slow pole at "
                        f"{p['slow_pole_rad_s']:.3g} rad/s and settles in {p['settling_s']:.3f} s",
        "peak_deg.theta.manoeuvre": f"set by the outer loop's demand (x's "
                                    f"{a['step_m']['x']:g} m step asks for "
                                    f"{a['initial_demand_mps2']['x']:.3g} m/s^2) and the tilt "
                                    f"clamp ({tilt:g} deg: g tan({tilt:g} deg) = {alim:.3g} "
                                    "m/s^2), not by the inner loop",
        "peak_deg.theta.disturbance": "the paper's 'max overshoot' read as the peak angle "
                                      "while d acts",
        "peak_deg.phi.manoeuvre": f"roll moves y: a {a['step_m']['y']:g} m step against x's "
                                  f"{a['step_m']['x']:g} m",
        "peak_deg.phi.disturbance": f"d acts on {ax}; roll reacts only through yaw = "
                                    f"{a['yaw_deg']:.3g} deg, which mixes {ax} into the "
                                    "body's roll axis",
        "disturbance_rms_m": f"d enters the {ax} translation, which only the outer PD sees: "
                             "no LESO observes it, so both controllers reject it alike",
    }


def readings(base: Disturbance | None = None) -> dict[str, Disturbance]:
    """The four readings of the paper's disturbance, keyed ``unit/time``: ``base`` (the
    scenario's: its start, axis and scale; default the paper's, on x from t = 5 s) with
    each unit and time argument."""
    base = Disturbance(start_s=5.0, axis="x") if base is None else base
    out = {}
    for unit in ("acceleration", "force"):
        for time in ("absolute", "shifted"):
            d = replace(base, enabled=True, unit=unit, time=time)
            out[d.reading] = d
    return out


def reproduce(scenario: Scenario) -> dict:
    """Run LADRC and PD under every reading (and PD with the derivative on the
    measurement, under the headline reading); returns the ``swarm paper --json`` object."""
    reads = readings(scenario.disturbance)
    batch = [replace(scenario, disturbance=d) for d in reads.values()]
    results = {"ladrc": simulate_batch(batch, kind="ladrc"),
               "pd": simulate_batch(batch, kind="pd")}
    by_reading: dict[str, dict] = {}
    for k, name in enumerate(reads):
        by_reading[name] = {
            ctrl: step_metrics(res[k].scenario, res[k].logs.t, res[k].logs.state[:, 0],
                               res[k].logs.reference[:, 0]) | {
                "saturation_time_s": float(res[k].saturated_steps[0] * scenario.dt_s)}
            for ctrl, res in results.items()}
    meas_pd = replace(scenario.controller,
                      pd=replace(scenario.controller.pd, derivative="measurement"))
    pm = simulate_batch([replace(scenario, disturbance=reads[HEADLINE],
                                 controller=meas_pd)], kind="pd")[0]
    pd_meas = step_metrics(pm.scenario, pm.logs.t, pm.logs.state[:, 0],
                           pm.logs.reference[:, 0])
    paper: dict[str, dict[str, float]] = {}
    for key, (lad, pd) in PAPER.items():
        paper.setdefault("ladrc", {})[key] = lad
        paper.setdefault("pd", {})[key] = pd
    logs = results["ladrc"][list(reads).index(HEADLINE)].logs
    an = analysis(scenario, logs.state[0, 0, 0:3], logs.reference[-1, 0], reads)
    return {
        "ladrc": by_reading[HEADLINE]["ladrc"],
        "pd": by_reading[HEADLINE]["pd"],
        "paper": paper,
        "readings": by_reading,
        "headline_reading": HEADLINE,
        "pd_derivative_on_measurement": pd_meas,
        "analysis": an,
        "notes": notes(an),
    }


def _paper_value(key: str, ctrl: int) -> float | None:
    base = key.rsplit(".", 1)[0] if key.startswith("peak_deg") else key
    pair = PAPER.get(base)
    return None if pair is None else pair[ctrl]


def _fmt(v: float | None, key: str = "settling_s") -> str:
    """One of our figures (of metric ``key``); None (JSON's null) or NaN: it has none."""
    if v is None or v != v:
        return "not settled" if key.startswith("settling_s") else "n/a"
    return f"{v:.3g}"


def _fmt_paper(v: float | None) -> str:
    return "-" if v is None else f"{v:.3g}"


def _wrap(text: str, indent: str = "  ") -> str:
    # The table's width, give or take: the README pastes it in a fence.
    return textwrap.fill(text, width=92, subsequent_indent=indent)


def table(result: dict, with_notes: bool = True) -> str:
    """The side-by-side text table of :func:`reproduce`'s result, or of that result read
    back from its JSON (where a missing figure is null); ``with_notes``: the "why rows
    differ" lines at the end."""
    a = result["analysis"]
    lines = []
    head = result["headline_reading"]
    lines.append(f"Paper Table 2 vs ours ({a['duration_s']:g} s at {1.0 / a['dt_s']:g} Hz; "
                 f"headline reading: d as {head}; PD derivative on the {a['pd_derivative']})")
    lines.append(f"{'metric':40} {'LADRC ours':>11} {'paper':>7} {'PD ours':>11} "
                 f"{'paper':>7}")
    for key, label in ROWS:
        lo, po = result["ladrc"][key], result["pd"][key]
        lines.append(f"{label:40} {_fmt(lo, key):>11} {_fmt_paper(_paper_value(key, 0)):>7} "
                     f"{_fmt(po, key):>11} {_fmt_paper(_paper_value(key, 1)):>7}")
    lines.append("")
    lines.append("Error norm under d, RMS [m], per reading of d (unit/argument):")
    lines.append(f"{'reading':22} {'LADRC':>8} {'PD':>8} {'LADRC sat [s]':>14} "
                 f"{'PD sat [s]':>11} {'peak d [m/s^2]':>15}")
    peaks = a["disturbance_peak_mps2"]
    for name, row in result["readings"].items():
        lines.append(f"{name:22} {_fmt(row['ladrc']['disturbance_rms_m'], 'rms'):>8} "
                     f"{_fmt(row['pd']['disturbance_rms_m'], 'rms'):>8} "
                     f"{row['ladrc']['saturation_time_s']:>14.3f} "
                     f"{row['pd']['saturation_time_s']:>11.3f} {peaks[name]:>15.3g}")
    tilt, alim = a["tilt_max_deg"], a["tilt_limited_accel_mps2"]
    over = [name for name, peak in peaks.items() if peak > alim]
    lines.append(_wrap(f"  peak d: the largest |d| while it acts (force readings: d / m, m = "
                       f"{a['mass_kg']:g} kg); the tilt limit allows g tan({tilt:g} deg) = "
                       f"{alim:.3g} m/s^2, so " + (
                           f"neither controller can hold {a['disturbance_axis']} under "
                           f"{', '.join(over)}" if over else "every reading can be held")))
    pm, p, o = result["pd_derivative_on_measurement"], a["inner_pd"], a["outer_pd"]
    slower = "slower" if p["slow_pole_rad_s"] > o["slow_pole_rad_s"] else "faster"
    lines.append("")
    lines.append(_wrap("PD with the derivative on the measurement (headline reading): "
                       f"x settling {_fmt(pm['settling_s.x'])}, error norm under d RMS "
                       f"{_fmt(pm['disturbance_rms_m'], 'rms')} m (its s^2 + {p['kd']:g} s + "
                       f"{p['kp']:g} attitude loop, slow pole {p['slow_pole_rad_s']:.3g} rad/s, "
                       f"is {slower} than the outer loop's {o['slow_pole_rad_s']:.3g} rad/s)"))
    if with_notes:
        lines.append("")
        lines.append("Why rows differ from the paper:")
        for key, why in result["notes"].items():
            lines.append(_wrap(f"  {key}: {why}", indent="    "))
    return "\n".join(lines)
