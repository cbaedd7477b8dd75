"""Bode, Nyquist and gang-of-four plots of the inner loops (``swarm margins --out DIR``).

One figure of each per channel, every linear kind overlaid: the discrete loop as the
simulator flies it (solid) and with the delay and motor lag (dashed). Written as
``DIR/plots/{bode,nyquist,gangof4}_<channel>.png`` (matplotlib's Agg backend).

The gang of four at the plant input (loop ``L = -K_y P``): ``S = 1/(1 + L)``,
``T = L/(1 + L)``, ``P S`` (input disturbance to ``y``) and ``K S`` (noise on ``y`` to
``u``), with ``P`` the plant's ``u -> y`` and ``K = -L / P`` the controller seen from
``y`` (its rate input taken as ``y'``).
"""

from __future__ import annotations

from pathlib import Path

import control as ct
import matplotlib
import numpy as np

from swarm.analysis.margins.inner import CASES, grid, response

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # (after the backend is chosen)

SHOWN = {"bare": "-", "delay_motor": "--"}  # the cases plotted, and their line style
assert set(SHOWN) <= set(CASES)
# The gang of four stops at half the top frequency: the sampled plant's zero at z = -1
# (the Nyquist frequency) makes K = -L / P blow up there.
GANG_TOP = 0.5


def write_plots(loops: dict, out: Path, model: str = "discrete") -> list[Path]:
    """Write the figures of :func:`swarm.analysis.margins.inner.inner_loops`' ``loops`` into
    ``out/plots``; returns their paths."""
    plots = out / "plots"
    plots.mkdir(parents=True, exist_ok=True)
    written = []
    for ch, by_kind in loops.items():
        colours = dict(zip(by_kind, plt.rcParams["axes.prop_cycle"].by_key()["color"],
                           strict=False))
        for name, draw in (("bode", _bode), ("nyquist", _nyquist), ("gangof4", _gang)):
            fig = draw(ch, by_kind, model, colours)
            path = plots / f"{name}_{ch}.png"
            fig.savefig(path, dpi=110)
            plt.close(fig)
            written.append(path)
    return written


def _loops(by_kind: dict, model: str):
    for kind, by_model in by_kind.items():
        for case, style in SHOWN.items():
            yield kind, case, style, by_model[model][case].open, by_model[model][case].plant_y


def _bode(ch: str, by_kind: dict, model: str, colours: dict):
    fig, (am, ap) = plt.subplots(2, 1, sharex=True, figsize=(8, 6))
    for kind, case, style, lp, _ in _loops(by_kind, model):
        w = grid(None if ct.isctime(lp) else float(lp.dt))
        lj = response(lp, w)
        am.semilogx(w, 20 * np.log10(np.abs(lj)), style, color=colours[kind],
                    label=f"{kind} / {case}")
        ph = np.degrees(np.unwrap(np.angle(lj)))
        ph -= 360.0 * np.ceil(ph[0] / 360.0)  # (the low-frequency end in (-360, 0])
        ap.semilogx(w, ph, style, color=colours[kind])
    am.axhline(0.0, color="grey", lw=0.5)
    ap.axhline(-180.0, color="grey", lw=0.5)
    am.set_ylabel("|L| [dB]")
    ap.set_ylabel("arg L [deg]")
    ap.set_xlabel("frequency [rad/s]")
    am.set_title(f"{ch}: open loop at the plant input ({model})")
    am.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    return fig


def _nyquist(ch: str, by_kind: dict, model: str, colours: dict):
    fig, ax = plt.subplots(figsize=(6, 6))
    for kind, case, style, lp, _ in _loops(by_kind, model):
        lj = response(lp, grid(None if ct.isctime(lp) else float(lp.dt)))
        ax.plot(lj.real, lj.imag, style, color=colours[kind], label=f"{kind} / {case}")
        ax.plot(lj.real, -lj.imag, style, color=colours[kind], alpha=0.3)
    t = np.linspace(0, 2 * np.pi, 200)
    ax.plot(np.cos(t), np.sin(t), color="grey", lw=0.5)
    ax.plot([-1], [0], "k+", ms=12)
    ax.set_xlim(-3, 1)
    ax.set_ylim(-2, 2)
    ax.set_aspect("equal")
    ax.set_xlabel("Re L")
    ax.set_ylabel("Im L")
    ax.set_title(f"{ch}: Nyquist ({model}; the unit circle, -1)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def _gang(ch: str, by_kind: dict, model: str, colours: dict):
    fig, axes = plt.subplots(2, 2, sharex=True, figsize=(9, 6))
    titles = ("S = 1/(1+L)", "T = L/(1+L)", "PS (input disturbance -> y)",
              "KS (noise on y -> u)")
    for kind, case, style, lp, py in _loops(by_kind, model):
        w = grid(None if ct.isctime(lp) else float(lp.dt))
        w = w[w <= GANG_TOP * w[-1]]
        lj = response(lp, w)
        s = 1.0 / (1.0 + lj)
        p = response(py, w)
        curves = (s, lj * s, p * s, -lj / np.where(p == 0, np.nan, p) * s)
        for ax, c in zip(axes.flat, curves, strict=True):
            ax.semilogx(w, 20 * np.log10(np.abs(c)), style, color=colours[kind],
                        label=f"{kind} / {case}")
    for ax, title in zip(axes.flat, titles, strict=True):
        ax.set_title(title, fontsize=9)
        ax.set_ylabel("[dB]")
    for ax in axes[1]:
        ax.set_xlabel("frequency [rad/s]")
    axes[0, 0].legend(fontsize=6, ncol=2)
    fig.suptitle(f"{ch}: gang of four ({model})")
    fig.tight_layout()
    return fig
