"""``swarm compare``: consensus + LADRC against decentralised PD on the same wind and seed.

Both halves of the comparison are varied one at a time too (a 2 x 2 design), so a
difference can be traced to the coupling (consensus or decentralised references) or to
the inner loops (LADRC or PD).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from swarm.analysis import metrics, rundir
from swarm.analysis.report import formation_errors, formation_metrics, write_run
from swarm.engine.sim import RunResult, simulate
from swarm.formation.consensus import Coupling
from swarm.model.dynamics import derivatives
from swarm.scenario import Scenario

# (kind, coupling) for each controller compared; the first two are the headline.
CONTROLLERS: dict[str, tuple[str, Coupling]] = {
    "consensus_ladrc": ("ladrc", "consensus"),
    "decentralised_pd": ("pd", "decentralised"),
    "decentralised_ladrc": ("ladrc", "decentralised"),
    "consensus_pd": ("pd", "consensus"),
}
PAPER = {"consensus_ladrc": {"max_formation_error_m": 0.2},
         "decentralised_pd": {"max_formation_error_m": 0.5},
         "claim": "three drones hold a triangle under wind with position errors below "
                  "0.2 m (consensus + LADRC) against 0.5 m (decentralised PD)"}


def wind_push(result: RunResult) -> np.ndarray:
    """Acceleration the air exerts on each drone, ``(T, N)`` [m/s^2]: the model's
    translational derivative (:func:`swarm.model.dynamics.derivatives`, its one drag law) in the
    logged air less in still air, at the logged states and rotor speeds."""
    s, lg = result.scenario, result.logs
    with_air = derivatives(lg.state, lg.rotor_speed, s.vehicle, wind=lg.wind)[..., 3:6]
    still = derivatives(lg.state, lg.rotor_speed, s.vehicle)[..., 3:6]
    return np.linalg.norm(with_air - still, axis=-1)


def gust_arrivals(scenario: Scenario, positions: np.ndarray, t: np.ndarray) -> list[float]:
    """When each gust's front first reaches a drone [s] (from the logged positions)."""
    from swarm.model.wind import WindField

    field = WindField(scenario.wind, scenario.seed)
    out = []
    for g, speed in zip(scenario.wind.gusts, field.gust_speeds, strict=True):
        n = np.array([np.cos(np.radians(g.heading_deg)), np.sin(np.radians(g.heading_deg)),
                      0.0])
        s = speed * (t[:, None] - g.start_s) - (positions - np.array(g.origin_m)) @ n
        hit = np.flatnonzero((s >= 0).any(axis=1))
        out.append(float(t[hit[0]]) if hit.size else float("nan"))
    return out


def settle_after(t: np.ndarray, e: np.ndarray, t_event: float, tol_m: float = 0.05,
                 hold_s: float = 1.0, before_s: float = 3.0) -> float:
    """Seconds from ``t_event`` until ``e`` is back within ``tol_m`` of its level in the
    ``before_s`` before the event, for at least ``hold_s``; NaN if it never is."""
    before = (t >= t_event - before_s) & (t < t_event)
    after = t >= t_event
    if not before.any() or not after.any() or not np.isfinite(t_event):
        return float("nan")  # (the event falls outside the run: nothing to measure)
    base = np.median(e[before])
    ok = e[after] <= base + tol_m
    ta = t[after]
    dt = t[1] - t[0]
    need = round(hold_s / dt)
    bad = np.flatnonzero(~ok)
    if bad.size == 0:
        return 0.0
    # The first good run of `need` samples after the last excursion began.
    for start in np.flatnonzero(ok):
        if start + need <= ok.size and ok[start:start + need].all() and start > bad[0]:
            return float(ta[start] - t_event)
    return float("nan")


def compare(scenario: Scenario, out: Path | None, plots: bool = True) -> dict:
    """Run every controller on the scenario; write a compare run directory if ``out``."""
    results = {name: simulate(scenario, kind=k, coupling=c)
               for name, (k, c) in CONTROLLERS.items()}
    t = results["consensus_ladrc"].logs.t
    summary: dict[str, dict] = {}
    errors, tracks = {}, {}
    lead = scenario.leader_index
    for name, res in results.items():
        fm = formation_metrics(res)
        pos = res.logs.state[:, :, 0:3]
        fe = formation_errors(scenario, t, pos, res.leader, losses=res.losses)
        errors[name], tracks[name] = fe, pos
        swarm_e = metrics.swarm_rms(np.delete(fe, lead, axis=1)) if fe.shape[1] > 1 else fe[:, 0]
        arrivals = gust_arrivals(scenario, pos, t)
        summary[name] = {
            **{k: v for k, v in fm["swarm"].items() if k != "window_s"},
            "settle_after_gust_s": [settle_after(t, swarm_e, a) for a in arrivals],
            "crashes": res.crashes,
            "drones": fm["drones"],
        }
    push = wind_push(results["consensus_ladrc"])
    keep = t >= scenario.trajectory.start_s
    marks = gust_arrivals(scenario, tracks["consensus_ladrc"], t)
    report = {
        **summary,
        "paper": PAPER,
        "scenario": scenario.name,
        "law": scenario.formation.law,
        "frame": scenario.formation.frame,
        "seed": scenario.seed,
        "window_s": [scenario.trajectory.start_s, scenario.duration_s],
        # (None when the run ends before the metrics' window starts)
        "wind_push_mps2": {"peak": float(push[keep].max()) if keep.any() else None,
                           "rms": float(np.sqrt(np.mean(push[keep] ** 2)))
                           if keep.any() else None},
        "gust_arrival_s": marks,
    }
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        for name, res in results.items():
            write_run(res, out / name, plots=plots, compare=str(out))
        rundir.write_json(out / "compare.json", report)
        if plots:
            from swarm.analysis.plots import compare_plots

            compare_plots(out, t, {k: errors[k] for k in ("consensus_ladrc",
                                                          "decentralised_pd")},
                          {k: tracks[k] for k in ("consensus_ladrc", "decentralised_pd")},
                          results["consensus_ladrc"].logs.wind, scenario.drone_ids,
                          scenario.name, marks,
                          claims={k: v["max_formation_error_m"] for k, v in PAPER.items()
                                  if isinstance(v, dict)})
    return report


def _f(v: float | None) -> str:
    return "  n/a" if v is None or v != v else f"{v:.3f}"


def table(report: dict) -> str:
    """The comparison as a text table."""
    lines = [f"{report['scenario']} (seed {report['seed']}, {report['law']} law, offsets in "
             f"the {report['frame']} frame), metrics over "
             f"{report['window_s'][0]:g}-{report['window_s'][1]:g} s; wind push peak "
             f"{_f(report['wind_push_mps2']['peak'])} m/s^2, RMS "
             f"{_f(report['wind_push_mps2']['rms'])} m/s^2",
             "",
             f"{'controller':22} {'RMS form. [m]':>13} {'max form. [m]':>13} "
             f"{'paper max':>9} {'RMS track [m]':>13} {'max track [m]':>13} "
             f"{'effort [rad/s]':>14} {'sat. [s]':>8} {'string gain':>11} "
             f"{'spacing gain':>12} {'min sep. [m]':>12}  settle after gusts [s]"]
    for name in CONTROLLERS:
        r = report[name]
        claim = report["paper"].get(name, {}).get("max_formation_error_m")
        lines.append(
            f"{name:22} {_f(r['rms_formation_error_m']):>13} "
            f"{_f(r['max_formation_error_m']):>13} {claim if claim else '-':>9} "
            f"{_f(r['rms_tracking_error_m']):>13} {_f(r['max_tracking_error_m']):>13} "
            f"{_f(r['control_effort_rad_s']):>14} "
            f"{r['saturation_time_s']:>8.3f} {_f(r['string_gain']):>11} "
            f"{_f(r['spacing_gain']):>12} {_f(r['min_separation_m']):>12}  "
            + ", ".join(_f(x) for x in r["settle_after_gust_s"]))
    for name in CONTROLLERS:
        for c in report[name]["crashes"]:
            lines.append(f"  {name}: drone {c['drone_id']} left the flight envelope at "
                         f"t = {c['t']:.3f} s ({c['reason']}); its run stopped there")
    lines.append("")
    lines.append("per drone (hops from the leader), RMS / max formation error [m]:")
    for name in ("consensus_ladrc", "decentralised_pd"):
        cells = [f"{i} ({d['hops']}): {_f(d['rms_formation_error_m'])} / "
                 f"{_f(d['max_formation_error_m'])}"
                 for i, d in report[name]["drones"].items() if d["role"] == "follower"]
        lines.append(f"  {name:20} " + "   ".join(cells))
    lines.append("")
    lines.append(f"paper: {report['paper']['claim']}")
    lines.append("formation error: distance from the drone's slot relative to the leader's "
                 "actual position; tracking error: distance from its own reference")
    lines.append("string gain: the largest ratio of the worst max formation error between "
                 "successive hop levels (<= 1: errors do not grow down the graph); spacing "
                 "gain: the same of the spacing errors (from the slot the talkers give)")
    lines.append("min sep.: the closest any two drones came over the whole run, take-off "
                 "included (metrics.json: which pair, when, and the time any pair was closer "
                 "than formation.min_separation_m)")
    return "\n".join(lines)
