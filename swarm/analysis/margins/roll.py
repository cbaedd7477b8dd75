"""The roll loop linearised at hover against the paper's claims (the README's block).

Every inner loop and kind, continuous and at the sample rate, with disk margins and
plots: :mod:`swarm.analysis.margins.inner` (``swarm margins`` prints both).

Plant (roll, at hover): ``phi'' = u3 / I_y - l K2 / I_y phi'``. Loop broken at the plant
input, negative feedback ``u = -C(s) y``:

- **LADRC**: the continuous LESO + law with the reference at zero is a linear controller
  from ``y`` to ``u``: with ``z' = (A - L C - B K) z + L y`` and ``u = -K z / b0``,
  ``C(s) = K (sI - A + L C + B K)^-1 L / b0`` (``K = [wc^2, 2 wc, 1]``, ``b0 = 1/I_y``).
- **Compensated PD**: ``C(s) = I_y (kp + kd s)`` on the plant with its drag cancelled.
  (Here the drag cancellation is taken into the plant; :mod:`swarm.analysis.margins.inner`
  breaks the loop at the actuator, where the cancelling ``l K2 phi'`` is part of
  the controller: the same closed loop, a slightly different ``L``.)

Each is evaluated bare, with one sample of delay (``exp(-s T)``, 3rd-order Pade) and with
a first-order motor lag ``1 / (tau s + 1)`` as well. The figures are checked against
each other: at the phase crossover ``|1 + L| = |1 - 1/GM|``, so the sensitivity peak
``Ms >= GM / |GM - 1|`` (``sensitivity_peak_bound_db``); and ``PM >= 2 asin(1 / (2 Ms))``
bounds ``Ms`` by the phase margin. The paper's own numbers fail the first check (see
:data:`PAPER`).

**No crossover.** A margin is infinite when its crossover does not exist: the gain
margin when the phase never crosses -180 deg, the phase margin when ``|L|`` never crosses
1. The text table prints ``inf``; ``swarm margins --json`` (strict JSON) prints ``null``
for the margin and for its crossover frequency, which does not exist either. With an
infinite gain margin the bound on ``Ms`` is 0 dB (``GM / (GM - 1) -> 1``).
"""

from __future__ import annotations

import math
import textwrap

import control as ct
import numpy as np

from swarm.control.ladrc import LadrcGains
from swarm.model.dynamics import Vehicle

# The paper: roll channel, LADRC vs PD: gain margin [dB], phase margin [deg], peak |S| [dB].
PAPER = {"ladrc": {"gain_margin_db": 10.0, "phase_margin_deg": 60.0, "sensitivity_peak_db": 2.0},
         "pd": {"gain_margin_db": 6.0, "phase_margin_deg": 45.0, "sensitivity_peak_db": 5.0}}

CASES = ("bare", "sample_delay", "delay_and_motor_lag")


def db(x: float) -> float:
    return 20.0 * math.log10(x) if x > 0 else float("-inf")


def ms_lower_bound_db(gain_margin_db: float | None) -> float:
    """The least sensitivity peak a gain margin allows, ``GM / |GM - 1|``, in dB.

    ``None`` (JSON's null) or infinity is no phase crossover: the bound is then 0 dB. A
    gain margin of exactly 0 dB puts a closed-loop pole on the axis: no finite bound."""
    if gain_margin_db is None or math.isinf(gain_margin_db):
        return 0.0
    gm = 10.0 ** (gain_margin_db / 20.0)
    return db(gm / abs(gm - 1.0)) if gm != 1 else float("inf")


def ladrc_controller(g: LadrcGains, b0: float) -> ct.StateSpace:
    """The LESO + law as a controller from ``y`` to ``-u`` (so ``L = C P``)."""
    wc, wo = g.omega_c, g.omega_o
    a = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
    lgain = np.array([[3 * wo], [3 * wo**2], [wo**3]])
    c = np.array([[1.0, 0.0, 0.0]])
    b = np.array([[0.0], [b0], [0.0]])
    k = np.array([[wc**2, 2 * wc, 1.0]]) / b0
    return ct.ss(a - lgain @ c - b @ k, lgain, k, 0.0)


def loop_figures(loop: ct.LTI) -> dict[str, float]:
    """Gain margin [dB], phase margin [deg], their frequencies, the peak of |S| [dB] and
    the least peak the gain margin allows [dB], and whether the closed loop is stable at
    all (margins of an unstable loop mean nothing)."""
    poles = ct.poles(ct.feedback(loop, 1))
    gm, pm, wg, wp = ct.margin(loop)
    w = np.logspace(-2, 5, 6000)
    resp = ct.frequency_response(loop, w)
    lj = np.squeeze(resp.complex)
    # sup |S| includes w -> inf, where S -> 1 / (1 + D): on a finite grid a peak that is
    # that limit would read as a hair below it (-0.00 dB).
    d_inf = float(np.squeeze(ct.ss(loop).D))
    ms = max(float(np.max(1.0 / np.abs(1.0 + lj))), 1.0 / abs(1.0 + d_inf))
    gm_db = db(gm) if np.isfinite(gm) else float("inf")
    return {"gain_margin_db": gm_db,
            "phase_margin_deg": float(pm), "phase_crossover_rad_s": float(wg),
            "gain_crossover_rad_s": float(wp), "sensitivity_peak_db": db(ms),
            "sensitivity_peak_bound_db": ms_lower_bound_db(gm_db),
            "stable": bool(np.all(poles.real < 0)),
            "slowest_closed_loop_pole": float(poles.real.max())}


def _b0(vehicle: Vehicle, g: LadrcGains) -> float:
    return 1.0 / vehicle.inertia_kg_m2[1] if g.b0 is None else g.b0


def roll_loops(vehicle: Vehicle, ladrc: LadrcGains, pd_kp: float, pd_kd: float,
               dt: float = 1e-3, motor_tau_s: float = 0.02) -> dict[str, dict[str, ct.LTI]]:
    """The open loops ``L = C P``: ``{controller: {case: L}}`` (cases :data:`CASES`)."""
    iy = vehicle.inertia_kg_m2[1]
    drag = vehicle.arm_m * vehicle.drag[1] / iy
    plant = ct.tf([1.0 / iy], [1.0, drag, 0.0])
    plant_comp = ct.tf([1.0 / iy], [1.0, 0.0, 0.0])  # PD cancels the known drag
    delay = ct.tf(*ct.pade(dt, 3))
    motor = ct.tf([1.0], [motor_tau_s, 1.0])
    b0 = _b0(vehicle, ladrc)
    controllers = {"ladrc": (ct.ss2tf(ladrc_controller(ladrc, b0)), plant),
                   "pd": (ct.tf([iy * pd_kd, iy * pd_kp], [1.0]), plant_comp)}
    return {name: dict(zip(CASES, (c * p, c * p * delay, c * p * delay * motor), strict=True))
            for name, (c, p) in controllers.items()}


def roll_margins(vehicle: Vehicle, ladrc: LadrcGains, pd_kp: float, pd_kd: float,
                 dt: float = 1e-3, motor_tau_s: float = 0.02) -> dict:
    """Figures of both controllers, bare / with sample delay / with delay and motor lag,
    with the gains they were computed for; the ``swarm margins --json`` object."""
    loops = roll_loops(vehicle, ladrc, pd_kp, pd_kd, dt, motor_tau_s)
    out: dict = {"motor_tau_s": motor_tau_s, "dt_s": dt,
                 "gains": {"ladrc": {"omega_c": ladrc.omega_c, "omega_o": ladrc.omega_o,
                                     "b0": _b0(vehicle, ladrc)},
                           "pd": {"kp": pd_kp, "kd": pd_kd}}}
    for name, cases in loops.items():
        out[name] = {case: loop_figures(loop) for case, loop in cases.items()}
    out["paper"] = {name: p | {"sensitivity_peak_bound_db": ms_lower_bound_db(
        p["gain_margin_db"])} for name, p in PAPER.items()}
    out["paper_consistent"] = {
        name: p["sensitivity_peak_db"] >= p["sensitivity_peak_bound_db"]
        for name, p in out["paper"].items()}
    return out


def _fig(v: float | None, spec: str) -> str:
    """A figure of :func:`roll_margins` or of its JSON: None (null) is no crossover, an
    infinite margin."""
    return format(float("inf") if v is None else v, spec)


def table(res: dict) -> str:
    """The text table of :func:`roll_margins`'s result, or of that result read back from
    its JSON (where an infinite margin is null)."""
    lines = [f"Roll loop at hover (loop broken at the plant input; delay = one {res['dt_s']:g} s "
             f"sample, motor lag tau = {res['motor_tau_s']:g} s)",
             f"{'controller / case':34} {'GM [dB]':>8} {'PM [deg]':>9} {'Ms [dB]':>8} "
             f"{'Ms >= (GM) [dB]':>16}"]
    for name in ("ladrc", "pd"):
        for case in CASES:
            f = res[name][case]
            if not f["stable"]:
                lines.append(f"{name + ' / ' + case:34} {'closed loop UNSTABLE (pole at '}"
                             f"{f['slowest_closed_loop_pole']:+.1f} rad/s)")
                continue
            lines.append(f"{name + ' / ' + case:34} {_fig(f['gain_margin_db'], '>8.2f')} "
                         f"{_fig(f['phase_margin_deg'], '>9.2f')} "
                         f"{_fig(f['sensitivity_peak_db'], '>8.2f')} "
                         f"{_fig(f['sensitivity_peak_bound_db'], '>16.2f')}")
        p = res["paper"][name]
        lines.append(f"{name + ' / paper':34} {p['gain_margin_db']:>8.2f} "
                     f"{p['phase_margin_deg']:>9.2f} {p['sensitivity_peak_db']:>8.2f} "
                     f"{p['sensitivity_peak_bound_db']:>16.2f}")
    for name, ok in res["paper_consistent"].items():
        if not ok:
            p = res["paper"][name]
            lines.append(textwrap.fill(
                f"paper's {name}: a {p['gain_margin_db']:g} dB gain margin forces "
                f"Ms >= {p['sensitivity_peak_bound_db']:.2f} dB, but it reports "
                f"{p['sensitivity_peak_db']:g} dB: the figures contradict each other",
                width=92, subsequent_indent="  "))
    return "\n".join(lines)
