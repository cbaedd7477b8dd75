"""``swarm compare SCENARIO --controllers K1,K2,...``: the paper's Table 5 (tracking,
disturbance rejection, robustness, chattering, cost per step) measured for each
controller kind on one scenario, seed and wind, beside the paper's column.

For each kind (formations: every drone flies it, on consensus references):

- **tracking**: one drone, the step's settling time (2 %) and overshoot, the worst axis
  of x, y, z, before the first disturbance (the test signal or the payload); a
  formation, the RMS and max formation and tracking errors after ``trajectory.start_s``;
- **rejection**: the RMS and max tracking error while the disturbance acts (one drone:
  from the first disturbance on; a formation: the whole window, in its wind);
- **payload** (when the scenario picks one up): the RMS and max tracking error over the
  5 s after it and the time until the error is back within each of
  :data:`RECOVERY_BANDS_M` of its level before (a coarse and a fine one: a loop can be
  first back to the first and last to the second, as fixed-``b0`` LADRC is);
- **robustness**: the worst of the rejection RMS over the plants :data:`PLANT_ERRORS`
  (mass and inertia 20 % off the model the controllers know; for the LADRC kinds that is
  a ``b0`` 17-25 % off), and how many of them crashed;
- **chattering**: the fraction of the torque inputs' power (``u2``, ``u3``, their mean
  removed) above :data:`CHATTER_HZ`, from the logged inputs (needs ``log_hz`` of at
  least four times that);
- **cost**: the measured time of one control update (:mod:`swarm.analysis.timing`), and
  for ``mpc`` its QP's solve time.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from swarm.analysis import metrics, rundir, timing
from swarm.analysis.compare import settle_after
from swarm.analysis.report import formation_metrics, write_run
from swarm.engine.sim import RunResult, simulate, simulate_batch
from swarm.scenario import Scenario

CHATTER_HZ = 10.0  # chattering: the inputs' power above this frequency [Hz]
PLANT_ERRORS = tuple((m, i) for m in (0.8, 1.2) for i in (0.8, 1.2))  # (mass, inertia) scales
PAYLOAD_WINDOW_S = 5.0
RECOVERY_BANDS_M = (0.02, 0.005)  # back within 2 cm, within 5 mm [m]

# The paper's Table 5 (its qualitative columns as printed).
PAPER = {
    "ladrc": {"settling_s": "2.5-3.5", "overshoot_pct": "5-10", "rejection": "Excellent",
              "complexity": "Medium"},
    "pd": {"settling_s": "2.0-3.0", "overshoot_pct": "15-20", "rejection": "Good",
           "complexity": "Low"},
    "smc": {"settling_s": "2.8-4.0", "overshoot_pct": "5-15", "rejection": "Excellent",
            "complexity": "High"},
    "backstepping": {"settling_s": "3.5-5.0", "overshoot_pct": "10-20", "rejection": "Fair",
                     "complexity": "High"},
    "mpc": {"settling_s": "2.0-2.5", "overshoot_pct": "0-5", "rejection": "Good",
            "complexity": "Very High"},
}


def chattering(t: np.ndarray, inputs: np.ndarray, keep: np.ndarray) -> float | None:
    """The fraction of the power of ``inputs[..., 1:3]`` (pitch and roll torques, their
    mean removed) above :data:`CHATTER_HZ` over the samples ``keep``; None when the
    samples are too slow to see it or there is no power."""
    if keep.sum() < 8:
        return None
    dt = float(t[1] - t[0])
    if 1.0 / dt < 4 * CHATTER_HZ:
        return None
    u = inputs[keep][..., 1:3].reshape(int(keep.sum()), -1)
    u = u[:, np.isfinite(u).all(axis=0)]
    if u.size == 0:
        return None
    spec = np.abs(np.fft.rfft(u - u.mean(axis=0), axis=0)) ** 2
    f = np.fft.rfftfreq(u.shape[0], dt)
    total = spec.sum()
    return float(spec[f > CHATTER_HZ].sum() / total) if total > 0 else None


def first_event_s(s: Scenario) -> float | None:
    """When the first disturbance of the run starts (the test signal, the payload) [s]."""
    events = [s.disturbance.start_s] if s.disturbance.enabled else []
    events += [s.plant.payload_at_s] if s.plant.payload_kg > 0 else []
    first = min(events, default=None)
    return first if first is not None and first < s.duration_s else None


def _windows(s: Scenario, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(the tracking window, the rejection window) as masks of ``t``: one drone, the step
    before the first disturbance and what follows it; a formation, both after
    ``trajectory.start_s`` (it meets its wind all along)."""
    event = first_event_s(s)
    if len(s.drones) == 1 and event is not None:
        return t < event, t >= event
    track = t >= s.trajectory.start_s
    return track, track


def _step(t: np.ndarray, state: np.ndarray, reference: np.ndarray, keep: np.ndarray
          ) -> tuple[float | None, float]:
    """(settling time [s], overshoot [%]) of the worst axis of x, y, z whose reference at
    the end of the samples ``keep`` is more than 1 cm from the start (as
    :func:`swarm.analysis.report.step_metrics` takes them); the settling time is None if an axis
    has not settled by the window's end."""
    settle: list[float] = []
    over = 0.0
    tw, yw = t[keep], state[keep]
    for k in range(3):
        y0, y1 = float(yw[0, k]), float(reference[keep][-1, k])
        if abs(y1 - y0) < 0.01:
            continue
        settle.append(metrics.settling_time(tw, yw[:, k], y1, y0))
        over = max(over, metrics.overshoot_pct(yw[:, k], y1, y0))
    if any(v != v for v in settle):
        return None, over
    return max(settle, default=0.0), over


def _rejection(res: RunResult, keep: np.ndarray) -> tuple[float | None, float | None]:
    e = metrics.error_norm(res.logs.state[:, :, 0:3], res.logs.reference)[keep]
    e = e[np.isfinite(e)]
    return (float(np.sqrt(np.mean(e ** 2))), float(e.max())) if e.size else (None, None)


def _payload(s: Scenario, res: RunResult) -> dict | None:
    p = s.plant
    if p.payload_kg <= 0 or p.payload_at_s >= s.duration_s:
        return None
    t = res.logs.t
    e = np.nanmax(metrics.error_norm(res.logs.state[:, :, 0:3], res.logs.reference), axis=1)
    after = (t >= p.payload_at_s) & (t < p.payload_at_s + PAYLOAD_WINDOW_S)
    back = {str(tol): settle_after(t, e, p.payload_at_s, tol_m=tol) for tol in RECOVERY_BANDS_M}
    return {"rms_m": float(np.sqrt(np.mean(e[after] ** 2))), "max_m": float(e[after].max()),
            # by band [m]; None: not back by the end
            "recovery_s": {k: v if np.isfinite(v) else None for k, v in back.items()}}


def measure(s: Scenario, kind: str, timed: bool = True) -> tuple[dict, RunResult]:
    """Table 5's figures for one kind on scenario ``s`` (see the module docstring); with
    ``timed`` False, without the timings (a figure that must be reproducible)."""
    res = simulate(s, kind=kind)
    t = res.logs.t
    track, reject = _windows(s, t)
    out: dict = {"crashes": res.crashes}
    if len(s.drones) == 1:
        out["settling_s"], out["overshoot_pct"] = _step(t, res.logs.state[:, 0],
                                                        res.logs.reference[:, 0], track)
    else:
        sw = formation_metrics(res)["swarm"]
        for key in ("rms_formation_error_m", "max_formation_error_m", "rms_tracking_error_m",
                    "max_tracking_error_m"):
            out[key] = sw[key]
    out["rejection_rms_m"], out["rejection_max_m"] = _rejection(res, reject)
    out["payload"] = _payload(s, res)
    variants = [replace(s, plant=replace(s.plant, mass_scale=m, inertia_scale=i))
                for m, i in PLANT_ERRORS]
    worst, crashed = None, 0
    for v in simulate_batch(variants, kind=kind):
        crashed += bool(v.crashes)
        rms = _rejection(v, reject)[0]
        if rms is not None and not v.crashes:
            worst = rms if worst is None else max(worst, rms)
    out["robust_worst_rejection_rms_m"], out["robust_crashes"] = worst, crashed
    out["chattering"] = chattering(t, res.logs.inputs, track)
    out["update_us"] = timing.update_us(s, kind) if timed else None
    out["mpc_solve_us"] = (res.controller_stats[0]["solve_us"]
                           if timed and res.controller_stats else None)
    return out, res


def compare_kinds(scenario: Scenario, kinds: list[str], out: Path | None,
                  plots: bool = False, timed: bool = True) -> dict:
    """Every kind of ``kinds`` on ``scenario``; run directories under ``out/<kind>``."""
    report: dict = {
        "scenario": scenario.name, "seed": scenario.seed, "kinds": list(kinds),
        "drones": len(scenario.drones), "chatter_hz": CHATTER_HZ,
        "plant_errors": [{"mass_scale": m, "inertia_scale": i} for m, i in PLANT_ERRORS],
        "paper": {k: PAPER[k] for k in kinds if k in PAPER},
    }
    for kind in kinds:
        report[kind], res = measure(scenario, kind, timed)
        if out is not None:
            write_run(res, out / kind, plots=plots, compare=str(out))
    if out is not None:
        rundir.write_json(out / "compare.json", report)
    return report


def _f(v: object, fmt: str = ".3f") -> str:
    return "n/a" if v is None or v != v else format(v, fmt)


def table(report: dict) -> str:
    """The comparison as a text table, the paper's column beside ours."""
    single = report["drones"] == 1
    head = (f"{'controller':16} " + (f"{'settle [s]':>10} {'overshoot %':>11} " if single
                                     else f"{'RMS form.':>9} {'max form.':>9} ")
            + f"{'reject RMS':>10} {'reject max':>10} {'worst RMS':>9} {'crashed':>7} "
            f"{'chatter':>7} {'us/step':>7}  paper: settle, overshoot, rejection, complexity")
    lines = [f"{report['scenario']} (seed {report['seed']}): the paper's Table 5 measured; "
             f"errors [m]; worst RMS over {len(report['plant_errors'])} plants 20 % off the "
             f"model; chatter: the torques' power above {report['chatter_hz']:g} Hz", "", head]
    for k in report["kinds"]:
        r, p = report[k], report["paper"].get(k)
        cells = ([_f(r["settling_s"]), _f(r["overshoot_pct"], ".1f")] if single
                 else [_f(r["rms_formation_error_m"]), _f(r["max_formation_error_m"])])
        paper = (", ".join([p["settling_s"], p["overshoot_pct"], p["rejection"],
                            p["complexity"]]) if p else "-")
        lines.append(
            f"{k:16} " + (f"{cells[0]:>10} {cells[1]:>11} " if single
                          else f"{cells[0]:>9} {cells[1]:>9} ")
            + f"{_f(r['rejection_rms_m']):>10} {_f(r['rejection_max_m']):>10} "
            f"{_f(r['robust_worst_rejection_rms_m']):>9} {r['robust_crashes']:>7} "
            f"{_f(r['chattering']):>7} {_f(r['update_us'], '.2f'):>7}  {paper}")
    for k in report["kinds"]:
        r = report[k]
        if r["mpc_solve_us"]:
            q = r["mpc_solve_us"]
            lines.append(f"  {k}: its QP solves in {q['median']:.0f} us (median), "
                         f"{q['p99']:.0f} us (p99) over {q['count']} solves")
        if r["payload"]:
            q = r["payload"]
            back = ", ".join(f"within {float(b) * 1000:g} mm after {_f(v, '.2f')} s"
                             for b, v in q["recovery_s"].items())
            lines.append(f"  {k}: after the payload, RMS {_f(q['rms_m'])} m, max "
                         f"{_f(q['max_m'])} m; back {back}")
        for c in r["crashes"]:
            lines.append(f"  {k}: drone {c['drone_id']} left the flight envelope at "
                         f"t = {c['t']:.3f} s ({c['reason']})")
    return "\n".join(lines)
