"""Report plots (PNG, matplotlib's Agg backend: no display needed)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from swarm.analysis.metrics import error_norm

COLOURS = plt.rcParams["axes.prop_cycle"].by_key()["color"]


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _mark(ax, events: Sequence[float]) -> None:
    for t in events:
        ax.axvline(t, color="0.5", lw=0.8, ls=":")


def run_plots(out: Path, t: np.ndarray, state: np.ndarray, reference: np.ndarray,
              rotor_speed: np.ndarray, drone_ids: Sequence[int], title: str,
              rotor_max: float, marks: Sequence[float] = ()) -> list[Path]:
    """Positions, angles, rotor speeds and position errors of every drone.

    Shapes: ``t (T,)``, ``state (T, N, 12)``, ``reference (T, N, 3)``,
    ``rotor_speed (T, N, 4)``.
    """
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    n = state.shape[1]

    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for k, (ax, name) in enumerate(zip(axes, "xyz", strict=True)):
        for i in range(n):
            c = COLOURS[i % len(COLOURS)]
            ax.plot(t, state[:, i, k], color=c, lw=1.2, label=f"drone {drone_ids[i]}")
            ax.plot(t, reference[:, i, k], color=c, lw=0.8, ls="--")
        ax.set_ylabel(f"{name} [m]")
        ax.grid(alpha=0.3)
        _mark(ax, marks)
    axes[0].set_title(f"{title}: position (dashed: reference)")
    axes[0].legend(loc="best", fontsize=8, ncol=min(n, 4))
    axes[-1].set_xlabel("t [s]")
    paths.append(_save(fig, out / "positions.png"))

    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for k, (ax, name) in enumerate(zip(axes, ("theta (pitch)", "phi (roll)", "psi (yaw)"),
                                       strict=True)):
        for i in range(n):
            ax.plot(t, np.degrees(state[:, i, 6 + k]), color=COLOURS[i % len(COLOURS)],
                    lw=1.0, label=f"drone {drone_ids[i]}")
        ax.set_ylabel(f"{name} [deg]")
        ax.grid(alpha=0.3)
        _mark(ax, marks)
    axes[0].set_title(f"{title}: attitude")
    axes[-1].set_xlabel("t [s]")
    paths.append(_save(fig, out / "angles.png"))

    fig, axes = plt.subplots(n, 1, figsize=(8, 2.2 * n + 1), sharex=True, squeeze=False)
    for i in range(n):
        ax = axes[i, 0]
        for r in range(4):
            ax.plot(t, rotor_speed[:, i, r], lw=0.8, label=f"rotor {r + 1}")
        ax.axhline(rotor_max, color="k", lw=0.8, ls="--", label="limit")
        ax.set_ylabel(f"drone {drone_ids[i]}\n[rad/s]")
        ax.grid(alpha=0.3)
        _mark(ax, marks)
    axes[0, 0].set_title(f"{title}: rotor speeds")
    axes[0, 0].legend(loc="best", fontsize=7, ncol=5)
    axes[-1, 0].set_xlabel("t [s]")
    paths.append(_save(fig, out / "rotor_speeds.png"))

    fig, ax = plt.subplots(figsize=(8, 3.5))
    err = error_norm(state[:, :, 0:3], reference)
    for i in range(n):
        ax.plot(t, err[:, i], color=COLOURS[i % len(COLOURS)], lw=1.0,
                label=f"drone {drone_ids[i]}")
    ax.set_yscale("log")
    ax.set_ylabel("|p - reference| [m]")
    ax.set_xlabel("t [s]")
    ax.set_title(f"{title}: position error")
    ax.grid(alpha=0.3, which="both")
    ax.legend(loc="best", fontsize=8)
    _mark(ax, marks)
    paths.append(_save(fig, out / "errors.png"))
    return paths


def compare_plots(out: Path, t: np.ndarray, errors: dict[str, np.ndarray],
                  tracks: dict[str, np.ndarray], wind: np.ndarray,
                  drone_ids: Sequence[int], title: str, marks: Sequence[float] = (),
                  claims: dict[str, float] | None = None) -> list[Path]:
    """Formation error against time for each controller, top-view tracks, wind at each drone.

    Shapes: ``errors[name] (T, N)`` [m], ``tracks[name] (T, N, 3)``, ``wind (T, N, 3)``.
    """
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    names = list(errors)
    fig, axes = plt.subplots(len(names), 1, figsize=(9, 2.6 * len(names) + 0.6), sharex=True,
                             squeeze=False)
    ymax = max(float(np.nanmax(e)) for e in errors.values()) * 1.05
    for ax, name in zip(axes[:, 0], names, strict=True):
        e = errors[name]
        for i in range(e.shape[1]):
            ax.plot(t, e[:, i], color=COLOURS[i % len(COLOURS)], lw=0.9,
                    label=f"drone {drone_ids[i]}")
        ax.plot(t, np.sqrt(np.mean(e**2, axis=1)), color="k", lw=1.4, label="swarm RMS")
        if claims and name in claims:
            ax.axhline(claims[name], color="r", ls="--", lw=0.9,
                       label=f"paper: {claims[name]} m")
        ax.set_ylim(0, ymax)
        ax.set_ylabel(f"{name}\n[m]")
        ax.grid(alpha=0.3)
        _mark(ax, marks)
    axes[0, 0].set_title(f"{title}: formation error")
    axes[0, 0].legend(loc="upper right", fontsize=7, ncol=3)
    axes[-1, 0].set_xlabel("t [s]")
    paths.append(_save(fig, out / "formation_error.png"))

    fig, axes = plt.subplots(1, len(names), figsize=(5 * len(names), 4.8), squeeze=False)
    for ax, name in zip(axes[0], names, strict=True):
        tr = tracks[name]
        for i in range(tr.shape[1]):
            ax.plot(tr[:, i, 0], tr[:, i, 1], color=COLOURS[i % len(COLOURS)], lw=0.8,
                    label=f"drone {drone_ids[i]}")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(f"{name}: top view")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="best", fontsize=7)
    paths.append(_save(fig, out / "tracks.png"))

    fig, axes = plt.subplots(3, 1, figsize=(9, 6.5), sharex=True)
    for k, (ax, name) in enumerate(zip(axes, "xyz", strict=True)):
        for i in range(wind.shape[1]):
            ax.plot(t, wind[:, i, k], color=COLOURS[i % len(COLOURS)], lw=0.8,
                    label=f"drone {drone_ids[i]}")
        ax.set_ylabel(f"w_{name} [m/s]")
        ax.grid(alpha=0.3)
        _mark(ax, marks)
    axes[0].set_title(f"{title}: air velocity at each drone")
    axes[0].legend(loc="upper right", fontsize=7, ncol=4)
    axes[-1].set_xlabel("t [s]")
    paths.append(_save(fig, out / "wind.png"))
    return paths
