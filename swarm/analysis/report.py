"""Metrics of a run, and writing its run directory (files, plots)."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np

from swarm.analysis import metrics, rundir
from swarm.engine.sim import RunResult
from swarm.formation.consensus import build_graph, hops, talker_means
from swarm.formation.slots import world_offsets
from swarm.scenario import Scenario


def graph_edges(scenario: Scenario) -> list[list[int]]:
    """Formation edges to draw, as drone-id pairs (listener, talker)."""
    g = build_graph(scenario)
    ids = g.ids
    out = [[ids[i], ids[j]] for i in range(g.n) for j in range(g.n) if g.adjacency[i, j]]
    out += [[ids[i], ids[g.leader]] for i in range(g.n) if g.pinning[i]]
    return out


def step_metrics(scenario: Scenario, t: np.ndarray, state: np.ndarray,
                 reference: np.ndarray) -> dict:
    """The paper's Table 2 metrics for one drone: ``state (T, 12)``, ``reference (T, 3)``.

    The manoeuvre window is ``[0, disturbance start)``; the disturbance window the rest.
    """
    end = scenario.duration_s
    t_d = scenario.disturbance.start_s if scenario.disturbance.enabled else end
    man, dis = (0.0, t_d), (t_d, end)
    out: dict[str, float] = {}
    for k, name in enumerate("xyz"):
        target = float(reference[-1, k])
        out[f"settling_s.{name}"] = metrics.settling_time(t, state[:, k], target,
                                                          window=man)
        out[f"overshoot_pct.{name}"] = metrics.overshoot_pct(
            state[t < t_d, k], target, float(state[0, k]))
    out["settling_s.psi"] = metrics.settling_time(t, state[:, 8], scenario.trajectory.yaw_rad,
                                                  window=man)
    for k, name in ((6, "theta"), (7, "phi")):
        out[f"peak_deg.{name}.manoeuvre"] = np.degrees(metrics.peak_abs(t, state[:, k], man))
        out[f"peak_deg.{name}.disturbance"] = np.degrees(
            metrics.peak_abs(t, state[:, k], dis))
    err = metrics.error_norm(state[:, 0:3], reference)
    out["disturbance_rms_m"] = metrics.rms(t, err, dis)
    out["disturbance_max_m"] = float(err[(t >= t_d)].max()) if (t >= t_d).any() else np.nan
    out["disturbance_rms_m.x"] = metrics.rms(t, state[:, 0] - reference[:, 0], dis)
    return {k: float(v) for k, v in out.items()}


def alive_mask(state: np.ndarray) -> np.ndarray:
    """``(T, N)`` which drones have a logged state at each sample (a lost drone's rows
    after its loss are NaN)."""
    return np.isfinite(state[:, :, 0])


def formation_errors(scenario: Scenario, t: np.ndarray, positions: np.ndarray,
                     leader: np.ndarray, alive: np.ndarray | None = None,
                     losses: list[tuple[int, int]] | None = None) -> np.ndarray:
    """How far each drone is from its slot relative to the current leader's actual
    position ``(T, N)`` [m]: zero for the leader, NaN for a drone not alive and at
    samples with no leader. ``positions (T, N, 3)``; ``leader (T,)`` the leader's index
    at each sample, -1 for none (what the run recorded, :attr:`RunResult.leader`; a live
    view, what the messages say). ``losses``: the drones lost ``(tick, index)``, where
    ``formation.assign = "nearest"`` re-assigns the slots (:attr:`RunResult.losses`;
    default: the scenario's ``[[loss]]``)."""
    alive = np.isfinite(positions[:, :, 0]) if alive is None else np.asarray(alive, bool)
    lead = np.asarray(leader, np.int64)
    off = world_offsets(scenario, t, losses)
    err = metrics.formation_error(positions, off, np.maximum(lead, 0))
    err[np.arange(t.size), np.maximum(lead, 0)] = 0.0  # (not round-off)
    err[~alive | (lead < 0)[:, None]] = np.nan
    return err


def spacing_errors(scenario: Scenario, t: np.ndarray, positions: np.ndarray,
                   alive: np.ndarray | None = None) -> np.ndarray:
    """How far each follower is from the slot its talkers' actual positions give it
    ``(T, N)`` [m] (the spacing error of string-stability analysis; for a consensus
    follower its tracking error up to the exchange's sampling): NaN for the leader, and
    where the drone or any of its talkers is not alive."""
    alive = np.isfinite(positions[:, :, 0]) if alive is None else np.asarray(alive, bool)
    off = world_offsets(scenario, t)
    g = build_graph(scenario)
    anchors = np.where(alive[:, :, None], positions - off, np.nan)
    mean, has = talker_means(g, anchors)  # NaN wherever a talker is not alive
    err = np.linalg.norm(anchors - mean, axis=-1)
    err[:, ~has] = np.nan
    return err


def _finite_stats(e: np.ndarray) -> tuple[float | None, float | None]:
    """RMS and max of the finite values of ``e`` (None where there are none)."""
    e = e[np.isfinite(e)]
    return (float(np.sqrt(np.mean(e**2))), float(e.max())) if e.size else (None, None)


def _by_hop(per_drone: dict[int, float | None], hop: np.ndarray) -> dict[int, float]:
    """The worst of ``per_drone`` at each hop level > 0."""
    levels: dict[int, float] = {}
    for i, m in per_drone.items():
        if m is not None and hop[i] > 0:
            levels[int(hop[i])] = max(levels.get(int(hop[i]), 0.0), m)
    return dict(sorted(levels.items()))


def string_stability(form_max: dict[int, float | None], hop: np.ndarray,
                     spacing_max: dict[int, float | None] | None = None) -> dict:
    """How errors change with the graph distance from the leader.

    Args:
        form_max: max formation error per drone index (None: no sample).
        hop: ``(N,)`` hops from the leader (:func:`swarm.formation.consensus.hops`).
        spacing_max: max spacing error per drone index (:func:`spacing_errors`).

    Returns:
        ``max_formation_error_by_hop_m`` (the worst drone at each level) and the
        ``string_gain``: the largest ratio between successive levels (None with fewer
        than two follower levels); at or below 1 an error does not grow as it travels
        down the graph. Likewise ``max_spacing_error_by_hop_m`` and ``spacing_gain`` for
        the spacing errors, and ``spacing_growth_per_hop``: ``exp`` of the least-squares
        slope of their log against the level (the per-hop factor, robust to one level's
        noise).
    """
    out: dict = {}
    for name, per in (("formation", form_max), ("spacing", spacing_max)):
        if per is None:
            continue
        levels = _by_hop(per, hop)
        ratios = [levels[b] / levels[a] for a, b in itertools.pairwise(levels)
                  if b == a + 1 and levels[a] > 0]
        out[f"max_{name}_error_by_hop_m"] = {str(k): v for k, v in levels.items()}
        out["string_gain" if name == "formation" else "spacing_gain"] = (
            max(ratios) if ratios else None)
        if name == "spacing":
            ks = [k for k, v in levels.items() if v > 0]
            out["spacing_growth_per_hop"] = (
                float(np.exp(np.polyfit(ks, np.log([levels[k] for k in ks]), 1)[0]))
                if len(ks) >= 2 else None)
    return out


def formation_metrics(result: RunResult, window_start_s: float | None = None,
                      alive: np.ndarray | None = None) -> dict:
    """Formation and tracking errors, control effort and rotor saturation per drone and
    for the swarm, over the drones alive at each sample (formation errors against the
    current leader), and how close the drones came to each other (over the whole run:
    :func:`swarm.analysis.metrics.separation`); a figure with no sample is None."""
    s, lg = result.scenario, result.logs
    t = lg.t
    start = s.trajectory.start_s if window_start_s is None else window_start_s
    keep = t >= start
    pos = lg.state[:, :, 0:3]
    alive = alive_mask(lg.state) if alive is None else alive
    lead = result.leader
    form = formation_errors(s, t, pos, lead, alive, result.losses)
    spacing = spacing_errors(s, t, pos, alive)
    form[np.arange(t.size), np.maximum(lead, 0)] = np.nan  # a leader has no formation error
    track = metrics.error_norm(pos, lg.reference)
    effort = np.sqrt(np.mean((lg.rotor_speed - s.vehicle.hover_rotor_speed_rad_s) ** 2,
                             axis=-1))
    hop = hops(build_graph(s))
    sep = metrics.separation(t, pos, alive, s.formation.min_separation_m)
    # Time with a rotor limit binding in the window, from the logged samples (the
    # take-off's climb saturates by design; afterwards it should not).
    late_sat = (lg.saturation[keep] != 0) & alive[keep]
    dt_log = s.log_every * s.dt_s
    per: dict[str, dict] = {}
    for i, d in enumerate(s.drones):
        f_rms, f_max = _finite_stats(form[keep, i])
        t_rms, t_max = _finite_stats(track[keep, i])
        s_rms, s_max = _finite_stats(spacing[keep, i])
        per[str(d.id)] = {
            "role": "leader" if i == s.leader_index else "follower",
            "hops": int(hop[i]),
            "rms_formation_error_m": f_rms, "max_formation_error_m": f_max,
            "rms_tracking_error_m": t_rms, "max_tracking_error_m": t_max,
            "rms_spacing_error_m": s_rms, "max_spacing_error_m": s_max,
            "control_effort_rad_s": _finite_stats(effort[keep, i])[0],
            "saturation_time_s": float(result.saturated_steps[i] * s.dt_s),
            "saturation_after_start_s": float(late_sat[:, i].sum() * dt_log),
            "min_separation_m": _finite(sep["per_drone_m"][i]),
        }
    f_rms, f_max = _finite_stats(form[keep])
    t_rms, t_max = _finite_stats(track[keep])
    swarm = {
        "rms_formation_error_m": f_rms, "max_formation_error_m": f_max,
        "rms_tracking_error_m": t_rms, "max_tracking_error_m": t_max,
        "control_effort_rad_s": _finite_stats(effort[keep])[0],
        "saturation_time_s": float(result.saturated_steps.sum() * s.dt_s),
        "saturation_after_start_s": float(late_sat.any(axis=1).sum() * dt_log),
        **string_stability({i: per[str(d.id)]["max_formation_error_m"]
                            for i, d in enumerate(s.drones)}, hop,
                           {i: per[str(d.id)]["max_spacing_error_m"]
                            for i, d in enumerate(s.drones)}),
        "window_s": [start, s.duration_s],
        **_separation(s, sep),
    }
    return {"swarm": swarm, "drones": per}


def _finite(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def _separation(s: Scenario, sep: dict) -> dict:
    """The swarm's separation figures (over the whole run) for metrics.json, by drone id."""
    ids = s.drone_ids
    pairs = {f"{ids[i]}-{ids[j]}": _finite(sep["per_pair_m"][i, j])
             for i in range(len(ids)) for j in range(i + 1, len(ids))}
    return {"min_separation_m": sep["min_m"],
            "min_separation_pair": None if sep["pair"] is None else [ids[k] for k in sep["pair"]],
            "min_separation_t_s": sep["t_s"],
            "time_below_separation_s": sep["time_below_s"],
            "separation_threshold_m": s.formation.min_separation_m,
            "separation_by_pair_m": pairs}


def run_metrics(result: RunResult) -> dict:
    """Everything ``metrics.json`` holds for a run."""
    s, lg = result.scenario, result.logs
    out = {"controller": result.controller, **formation_metrics(result)}
    if result.safety is not None:
        out["safety"] = result.safety
    if len(s.drones) == 1:
        out["step"] = step_metrics(s, lg.t, lg.state[:, 0], lg.reference[:, 0])
    return out


def write_run(result: RunResult, out: Path, plots: bool = True, engine: str = "in-process",
              events: list[dict] | None = None, alive: np.ndarray | None = None,
              **manifest_extra: object) -> Path:
    """Write ``out/`` as a run directory (see :mod:`swarm.analysis.rundir`); returns ``out``."""
    s, lg = result.scenario, result.logs
    out.mkdir(parents=True, exist_ok=True)
    rundir.write_scenario(out / "scenario.toml", s)
    rundir.write_json(out / "manifest.json", rundir.manifest(
        s, result.controller, engine, graph_edges(s), **manifest_extra))
    if alive is None:
        alive = ~np.isnan(lg.state[:, :, 0])
    ids = np.array(s.drone_ids)
    rundir.write_trajectory(out / "trajectory.npz", t=lg.t, **lg.arrays(), alive=alive,
                            drone_ids=ids,
                            leader_id=np.where(result.leader >= 0, ids[result.leader], -1))
    rundir.write_json(out / "metrics.json", run_metrics(result))
    log = rundir.EventLog(out / "events.jsonl")
    for ev in events if events is not None else result.events:
        log.add(**ev)
    log.close()
    if plots:
        from swarm.analysis import plots as plotting

        marks = [s.disturbance.start_s] if s.disturbance.enabled else []
        marks += [g.start_s for g in s.wind.gusts]
        plotting.run_plots(out / "plots", lg.t, lg.state, lg.reference, lg.rotor_speed,
                           s.drone_ids, f"{s.name} ({result.controller})",
                           s.vehicle.rotor_speed_max_rad_s, marks)
    return out
