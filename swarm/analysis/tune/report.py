"""What ``swarm tune`` leaves in its run directory and prints: heat maps over the grid,
``tune.json`` (strict JSON), ``trial.toml`` (the nominal trial, runnable with ``swarm
run``) and the text table."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from swarm.analysis import rundir
from swarm.scenario import Scenario, scenario_to_toml

# map key -> (file stem, colour-bar label)
HEATMAPS = {"settling_mean_s": ("settling_time", "mean settling time [s] (failed: window)"),
            "overshoot_mean_pct": ("overshoot", "mean overshoot [%]"),
            "effort_mean": ("control_effort", "mean RMS input (N m, or N for z)"),
            "failure_rate": ("failure_rate", "failure rate [-]"),
            "phase_margin_deg": ("phase_margin", "nominal phase margin [deg]"),
            "score": ("score", "score J (lower is better)")}


def heatmaps(res: dict, folder: Path) -> list[Path]:
    """One PNG per figure of :data:`HEATMAPS`, ``omega_o`` across, ``omega_c`` up; the
    best point circled, ``omega_o / omega_c = 3`` dashed."""
    folder.mkdir(parents=True, exist_ok=True)
    wo, wc = np.asarray(res["grid"]["omega_o"]), np.asarray(res["grid"]["omega_c"])
    paths = []
    for key, (stem, label) in HEATMAPS.items():
        z = np.asarray(res["maps"][key], dtype=float)
        fig, ax = plt.subplots(figsize=(6.4, 5.0))
        im = ax.imshow(np.ma.masked_invalid(z), origin="lower", aspect="auto",
                       extent=_extent(wo, wc), cmap="viridis")
        fig.colorbar(im, ax=ax, label=label)
        line = np.linspace(wc.min(), wc.max(), 50)
        ax.plot(3 * line, line, "w--", lw=1, label="omega_o = 3 omega_c")
        if res.get("best"):
            ax.plot(res["best"]["omega_o"], res["best"]["omega_c"], "o", mfc="none",
                    mec="red", ms=12, mew=2, label="best")
        ax.set_xlim(*_extent(wo, wc)[:2])
        ax.set_ylim(*_extent(wo, wc)[2:])
        ax.set_xlabel("omega_o [rad/s]")
        ax.set_ylabel("omega_c [rad/s]")
        ax.set_title(f"{res['scenario']}: {res['channel']}, {res['trials']} trials a point")
        ax.legend(loc="upper left", fontsize=8)
        fig.tight_layout()
        path = folder / f"{stem}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths


def _extent(wo: np.ndarray, wc: np.ndarray) -> tuple[float, float, float, float]:
    def edges(v: np.ndarray) -> tuple[float, float]:
        h = (v[-1] - v[0]) / (len(v) - 1) / 2 if len(v) > 1 else 0.5
        return float(v[0] - h), float(v[-1] + h)
    return (*edges(wo), *edges(wc))


def write(res: dict, trial: Scenario, folder: Path) -> list[Path]:
    """``tune.json``, ``trial.toml`` and ``plots/*.png`` into ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "trial.toml").write_text(scenario_to_toml(trial))
    rundir.write_json(folder / "tune.json", res)
    return [folder / "tune.json", folder / "trial.toml", *heatmaps(res, folder / "plots")]


def _f(v: float | None, spec: str = ".3f") -> str:
    return "n/a" if v is None or not np.isfinite(v) else format(v, spec)


def table(res: dict) -> str:
    """The text summary of a sweep: the best point, the guideline beside the paper's,
    the held-out re-evaluation and (with ``--robustness``) the robustness figures."""
    t = res["timing"]
    lines = [f"swarm tune {res['scenario']}: channel {res['channel']}, "
             f"{len(res['grid']['omega_o'])} x {len(res['grid']['omega_c'])} grid, "
             f"{res['trials']} trials a point ({t['trials_run']} trials in "
             f"{t['wall_s']:.1f} s, {t['trials_per_s']:.0f} trials/s)",
             f"  trial: {res['trial']['description']}"]
    b = res["best"]
    if b is None:
        lines.append("  no eligible point (every point failed a trial or has too little "
                     "phase margin)")
        return "\n".join(lines)
    lines.append(f"  best: omega_o = {b['omega_o']:g}, omega_c = {b['omega_c']:g} "
                 f"(ratio {b['ratio']:.2f}), score {b['score']:.3f}: settling "
                 f"{_f(b['settling_mean_s'])} s, overshoot {_f(b['overshoot_mean_pct'], '.2f')} "
                 f"%, effort {_f(b['effort_mean'], '.3g')}, PM {_f(b['phase_margin_deg'], '.1f')} "
                 "deg")
    g = res["guideline"]
    o, p = g["ours"], g["paper"]
    lines += ["",
              f"  {'Table 4 (' + res['channel'] + ')':22} {'omega_o':>12} {'omega_c':>12} "
              f"{'ratio':>12}",
              f"  {'ours (good region)':22} {o['omega_o'][0]:>5.0f}-{o['omega_o'][1]:<6.0f} "
              f"{o['omega_c'][0]:>5.1f}-{o['omega_c'][1]:<6.1f} "
              f"{o['ratio'][0]:>5.2f}-{o['ratio'][1]:<6.2f}",
              f"  {'paper':22} {p['omega_o'][0]:>5g}-{p['omega_o'][1]:<6g} "
              f"{p['omega_c'][0]:>5g}-{p['omega_c'][1]:<6g} "
              f"{p['ratio'][0]:>5g}-{p['ratio'][1]:<6g}",
              f"  (good region: {o['points']} eligible points within "
              f"{100 * res['score']['good_tolerance']:.0f} % of the best score)", "",
              f"  held out (fresh draws)  {'wo':>6} {'wc':>6} {'score':>7} {'in-sample':>9} "
              f"{'ts [s]':>7} {'os [%]':>7} {'fail':>5}"]
    for h in res["heldout"]:
        lines.append(f"  {h['role']:22} {h['omega_o']:>6g} {h['omega_c']:>6g} "
                     f"{_f(h['score']):>7} {_f(h['in_sample_score']):>9} "
                     f"{_f(h['settling_mean_s']):>7} {_f(h['overshoot_mean_pct'], '.2f'):>7} "
                     f"{h['failure_rate']:>5.2f}")
    r = res.get("robustness")
    if r:
        lines += ["", f"  robustness of wo = {r['omega_o']:g}, wc = {r['omega_c']:g} over "
                      f"{r['draws']} draws: settling worst {_f(r['settling_worst_s'])} s, "
                      f"p95 {_f(r['settling_p95_s'])} s; phase margin worst "
                      f"{_f(r['phase_margin_worst_deg'], '.1f')} deg, 5th percentile "
                      f"{_f(r['phase_margin_p5_deg'], '.1f')} deg"]
    return "\n".join(lines)
