"""The view's uPlot charts: the error chart of one measure (formation error, the
default, or tracking error ``|p - r|``: :mod:`web.model`) per drone with the swarm RMS
(compare: a second chart with one RMS curve per controller), altitude per drone, and
rotor speeds of one drone or min/max over all. Charts show a rolling window; the whole
arrays are resent on each update.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import viser
import viser.uplot

from web.model import FORMATION, TRACKING, History
from web.names import short_label
from web.scene import assign_plot_data, css_color

__all__ = ["ERROR_CHOICES", "ROTOR_ALL", "ChartsMixin"]

ROTOR_ALL = "all drones: min/max"

ERROR_CHOICES = {FORMATION: "formation error", TRACKING: "tracking error ‖p − r‖"}
"""The error measures the charts can show (:mod:`web.model`), by key, as the dropdown
names them."""


class ChartsMixin:
    """The charts part of :class:`web.view.SwarmView`. It uses the view's ``server``,
    ``cfg``, ``layers``, ``compare``, ``metric``, ``formation_known``,
    ``formation_note`` and ``dd_rotor``, and keeps the ``plot_*`` handles."""

    server: Any
    cfg: Any
    layers: list[Any]
    compare: bool
    metric: str
    formation_known: bool
    formation_note: str | None
    dd_rotor: Any
    plot_err: Any
    plot_rms: Any
    plot_alt: Any
    plot_rotor: Any
    _err_note: Any
    _rotor_choice: str
    _rotor_rebuild: bool
    _chart_ids: tuple[tuple[int, ...], ...] | None
    _last_key: object
    _half_key: object

    def _series_labels(self) -> list[tuple[str, tuple[int, int, int]]]:
        out = []
        for layer in self.layers:
            for i, d in enumerate(layer.ids):
                prefix = f"{short_label(layer.source.controller)} " if self.compare else ""
                out.append((f"{prefix}d{d}", layer.color_of(i)))
        return out

    def error_titles(self) -> tuple[str, str]:
        """The titles of the error chart and (compare) of the RMS chart."""
        if self.metric == FORMATION:
            return "Formation error [m]", "Swarm RMS formation error [m]"
        if not self.formation_known:
            return ("Tracking error ‖p − r‖ [m] (no scenario: formation error unknown)",
                    "Swarm RMS tracking error [m] (no scenario)")
        return "Tracking error ‖p − r‖ [m]", "Swarm RMS tracking error [m]"

    def _error_note(self) -> str:
        if self.metric == FORMATION:
            text = ("Formation error: each drone's distance from its slot relative to the "
                    "current leader's actual position (the slots turn with the path when "
                    "formation.frame = \"path\"), as metrics.json and compare.json measure "
                    "it; zero for the leader; swarm RMS over the alive followers.")
            if self.formation_note:
                text += f" Unknown for some runs: {self.formation_note}."
        else:
            text = ("Tracking error ‖p − r‖: each drone's distance from its own position "
                    "reference; swarm RMS over the alive drones.")
            if self.formation_note:
                text += (f" The formation error needs the scenario ({self.formation_note}; "
                         "live: swarm web --scenario).")
        return f"<small>{text}</small>"

    def _rebuild_charts(self) -> None:
        gui = self.server.gui
        for h in (self.plot_err, self.plot_rms, self.plot_alt):  # the rotor chart: below
            if h is not None:
                h.remove()
        drones = self._series_labels()
        x = viser.uplot.Series(label="t [s]")
        scales = {"x": viser.uplot.Scale(time=False, auto=True)}
        per_drone = tuple(viser.uplot.Series(label=lab, stroke=css_color(c), width=1.5)
                          for lab, c in drones) or (viser.uplot.Series(label="no drones yet"),)
        empty = (np.zeros(1),) * (1 + len(per_drone))
        rms_series = tuple(
            viser.uplot.Series(label=f"RMS {short_label(layer.source.controller)}"
                               if self.compare else "swarm RMS",
                               stroke=css_color(layer.color_of(0) if self.compare else (0, 0, 0)),
                               width=2.5)
            for layer in self.layers)
        err_title, rms_title = self.error_titles()
        if self.compare:  # per drone of every run, then the RMS curves in a chart of their own
            self.plot_err = gui.add_uplot(empty, (x, *per_drone), title=err_title,
                                          scales=scales, aspect=1.8, order=40)
            self.plot_rms = gui.add_uplot(
                (np.zeros(1),) * (1 + len(rms_series)), (x, *rms_series),
                title=rms_title, scales=scales, aspect=1.8, order=41)
        else:  # per drone and the swarm RMS in one chart
            self.plot_err = gui.add_uplot((*empty, np.zeros(1)), (x, *per_drone, *rms_series),
                                          title=err_title, scales=scales,
                                          aspect=1.8, order=40)
            self.plot_rms = None
        if self._err_note is None:
            self._err_note = gui.add_markdown(self._error_note(), order=40.5)
        else:
            self._err_note.content = self._error_note()
        self.plot_alt = gui.add_uplot(empty, (x, *per_drone), title="Altitude z [m]",
                                      scales=scales, aspect=1.8, order=42)
        options = [ROTOR_ALL] + [lab for lab, _ in drones]
        self.dd_rotor.options = options
        if self._rotor_choice not in options:
            self._rotor_choice = ROTOR_ALL
            self.dd_rotor.value = ROTOR_ALL
        self._build_rotor_chart()
        self._chart_ids = tuple(layer.ids for layer in self.layers)
        self._last_key = self._half_key = None

    def _build_rotor_chart(self) -> None:
        if self.plot_rotor is not None:
            self.plot_rotor.remove()
        x = viser.uplot.Series(label="t [s]")
        if self._rotor_choice == ROTOR_ALL:
            series: tuple[viser.uplot.Series, ...] = (
                viser.uplot.Series(label="min", stroke="#1f77b4", width=1.5),
                viser.uplot.Series(label="max", stroke="#d62728", width=1.5))
        else:
            colours = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728")
            series = tuple(viser.uplot.Series(label=f"ω{k + 1}", stroke=colours[k], width=1.5)
                           for k in range(4))
        self.plot_rotor = self.server.gui.add_uplot(
            (np.zeros(1),) * (1 + len(series)), (x, *series),
            title=f"Rotor speed [rad/s] ({self._rotor_choice})",
            scales={"x": viser.uplot.Scale(time=False, auto=True)}, aspect=1.8, order=43)
        self._rotor_rebuild = False

    def _update_charts(self, hists: list[History], secondary: bool) -> None:
        """The error (and RMS) charts, of :attr:`metric`; the altitude and rotor charts
        too if ``secondary``."""
        if any(len(h.t) == 0 for h in hists):
            return
        ts = hists[0].t
        if self.compare:
            ts = np.linspace(max(h.t[0] for h in hists), max(h.t[-1] for h in hists),
                             self.cfg.chart_points)

        def on_axis(h: History, y: np.ndarray) -> np.ndarray:
            return y if h.t is ts else np.interp(ts, h.t, y)

        errs, rmss = [], []
        for h in hists:
            err, rms = h.errors(self.metric)
            errs += [on_axis(h, err[:, i]) for i in range(err.shape[1])]
            rmss.append(on_axis(h, rms))
        if self.plot_rms is None:
            assign_plot_data(self.plot_err, (ts, *errs, *rmss))
        else:
            assign_plot_data(self.plot_err, (ts, *errs))
            assign_plot_data(self.plot_rms, (ts, *rmss))
        if not secondary:
            return
        alts, rotors = [], []  # (only on the updates that send them)
        for h in hists:
            n = h.altitude.shape[1]
            alts += [on_axis(h, h.altitude[:, i]) for i in range(n)]
            rotors += [np.stack([on_axis(h, h.rotor_speed[:, i, r]) for r in range(4)], axis=1)
                       for i in range(n)]
        assign_plot_data(self.plot_alt, (ts, *alts))
        if self._rotor_choice == ROTOR_ALL:
            allr = np.concatenate(rotors, axis=1)
            assign_plot_data(self.plot_rotor, (ts, allr.min(axis=1), allr.max(axis=1)))
        else:
            labels = [lab for lab, _ in self._series_labels()]
            r = rotors[labels.index(self._rotor_choice)]
            assign_plot_data(self.plot_rotor, (ts, *(r[:, k] for k in range(4))))
