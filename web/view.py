"""The browser view of a swarm: a viser scene (:mod:`web.scene`, one layer per swarm)
and panel fed by a replay or live source (:mod:`web.replay`, :mod:`web.live`).

Panel: time, real-time factor, controller, message counters, drones alive, last event;
replay controls (play/pause, speed 0.25x..8x, seek slider, loop); compare layout
(side by side in a grid, or overlaid); the error measure and the charts
(:mod:`web.charts`); the camera follows the swarm (:mod:`web.camera`).

Load (``bench/web.py``): a pose update is two messages per layer (three with the wind
arrows) in one ``server.atomic()`` batch, at ``pose_hz``; the error chart, trails,
labels (their frame, and a label whose drone moved within the formation), camera and
time at ``chart_hz``; altitude and rotor charts and the wind grid at
half that, alternately; the other texts every ``text_every`` chart updates. Nothing but
the camera is sent while a replay is paused or the bus is silent.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import threading
import time
import warnings
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np
import viser

from web.camera import CameraMixin
from web.charts import ERROR_CHOICES, ROTOR_ALL, ChartsMixin
from web.clock import SPEEDS, PlaybackClock
from web.model import FORMATION, TRACKING, Frame, Source
from web.names import long_label, short_label
from web.replay import COMPARE_CONTROLLERS, CompareSource, ReplaySource
from web.scene import COMPARE_COLORS, SwarmLayer, ViewConfig, css_color

__all__ = ["SwarmView"]

log = logging.getLogger(__name__)


MARKED_EVENTS = {"action": None, "drone_lost": "lost", "leader_change": "new leader",
                 "stall": "stall", "crashed": "crash"}
"""The events a replay marks on its time slider, and their labels (an action's is its
own: lose, gust, shape)."""


def slider_marks(source: Any) -> tuple[tuple[float, str], ...] | None:
    """Marks for a replay's time slider: the actions taken and the faults, one mark a
    time with their labels (a loss taken as an action once; None: no such event; a
    compare directory: its first run's)."""
    events = getattr(source, "events", None)
    if events is None:
        sources = getattr(source, "sources", [])
        evs = [e for src in sources[:1] for e in src.events()]
    else:
        evs = events()
    at: dict[float, list[str]] = {}
    for e in evs:
        if e.kind in MARKED_EVENTS:
            label = MARKED_EVENTS[e.kind] or e.detail.split(":")[0]  # (an action's kind)
            labels = at.setdefault(round(float(e.t), 2), [])
            if label not in labels:
                labels.append(label)
    return tuple((t, ", ".join(x for x in v if not (x == "lost" and "lose" in v)))
                 for t, v in sorted(at.items())) or None


class SwarmView(CameraMixin, ChartsMixin):
    """A viser scene and panel showing one source (or the runs of a compare).

    Call :meth:`step` to update once, or :meth:`start` for the background loop (as
    :func:`serve` does).

    Args:
        server: the viser server to draw into.
        source: a :class:`~web.replay.ReplaySource`, :class:`~web.live.LiveSource`
            (or anything with the :class:`~web.model.Source` interface) or a
            :class:`~web.replay.CompareSource`.
        config: rates, windows and sizes.
        playing: a replay starts playing.
    """

    def __init__(self, server: viser.ViserServer, source: Source | CompareSource,
                 config: ViewConfig | None = None, *, playing: bool = True) -> None:
        self.server = server
        self.cfg = config or ViewConfig()
        self.source = source
        self.compare = isinstance(source, CompareSource)
        sources: list[Source] = ([*source.sources] if isinstance(source, CompareSource)
                                 else [source])
        self.live = any(s.live for s in sources)
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._started = False
        self._tick = 0
        self._last_key: object = None
        self._rtf_samples: deque[tuple[float, float]] = deque(maxlen=64)
        self._chart_ids: tuple[tuple[int, ...], ...] | None = None
        self._rotor_choice = ROTOR_ALL
        self._rotor_rebuild = False
        self.step_errors = 0
        # called with the first source's frame at chart_hz (the steering gizmo follows it)
        self.frame_hooks: list[Callable[[Frame], None]] = []
        self._slow_count = 0
        self._half_key: object = None
        self._status: object = None
        self.camera_set = False
        self.camera_target: np.ndarray | None = None  # (3,) the smoothed look-at [m]
        self.camera_radius = 0.0  # the swarm's radius about its centroid [m]
        self._reframe = False  # next follow also sets the distance (the layout changed)
        # formation error by default where a source can compute it, else tracking error
        notes = [s.formation_note for s in sources]
        self.formation_note = next((n for n in notes if n), None)  # why not, for some
        self.formation_known = not all(notes)
        self.metric = FORMATION if self.formation_known else TRACKING

        server.scene.set_up_direction("+z")
        self.ground = server.scene.add_grid("/ground", width=40.0, height=40.0, plane="xy",
                                            cell_size=1.0, section_size=5.0)
        n0 = 0
        self.layers: list[SwarmLayer] = []
        for k, s in enumerate(sources):
            hue = None
            if self.compare:
                idx = (COMPARE_CONTROLLERS.index(s.controller)
                       if s.controller in COMPARE_CONTROLLERS else k)
                hue = COMPARE_COLORS[idx % len(COMPARE_COLORS)]
            name = long_label(s.controller) if self.compare else (s.name or s.controller)
            self.layers.append(SwarmLayer(server, k, s, name, n0, self.cfg, hue))
            n0 += max(len(s.drone_ids), 3)

        self.clock: PlaybackClock | None = None
        if not self.live:
            replays: list[ReplaySource] = sources  # type: ignore[assignment]
            self.clock = PlaybackClock(min(r.t_start for r in replays),
                                       max(r.t_end for r in replays), playing=playing)
        self._build_panel()
        for layer in self.layers:
            layer.ensure_drones(layer.source.drone_ids)
        if self.compare:
            self.set_layout(self.dd_layout.value)
        self._set_camera()
        self._rebuild_charts()
        server.on_client_connect(self._on_client_connect)

    # -- panel

    def _build_panel(self) -> None:
        gui = self.server.gui
        self.server.gui.configure_theme(control_width="large")
        title = "live" if self.live else ("compare" if self.compare else "replay")
        gui.add_markdown(f"**ladrc-swarm** ({title})", order=0)
        self.txt_time = gui.add_text("Time [s]", "-", disabled=True, order=1)
        self.txt_rtf = gui.add_text("Real-time factor", "-", disabled=True, order=2)
        ctrl = " vs ".join(layer.source.controller for layer in self.layers)
        self.txt_ctrl = gui.add_text("Controller", ctrl, disabled=True, order=3)
        self.txt_drones = gui.add_text("Drones", "-", disabled=True, order=4)
        self.txt_msgs = gui.add_text("Messages", "-" if self.live else "replay (no messages)",
                                     disabled=True, order=5)
        self.txt_event = gui.add_text("Last event", "-", disabled=True, order=6)
        if self.clock is not None:
            with gui.add_folder("Replay", order=10):
                self.btn_play = gui.add_button("Pause" if self.clock.playing else "Play")
                self.dd_speed = gui.add_dropdown("Speed", SPEEDS, initial_value="1x")
                self.sl_time = gui.add_slider("Time [s]", self.clock.t_start, self.clock.t_end,
                                              0.02, self.clock.t_start,
                                              marks=slider_marks(self.source))
                self.cb_loop = gui.add_checkbox("Loop", True)
            self.btn_play.on_click(lambda _: self.toggle_play())
            self.dd_speed.on_update(lambda _: self.set_speed(float(self.dd_speed.value[:-1])))
            self.sl_time.on_update(self._on_slider)
            self.cb_loop.on_update(lambda _: setattr(self.clock, "loop", self.cb_loop.value))
        with gui.add_folder("Scene", order=20, expand_by_default=not self.compare):
            if self.compare:
                self.dd_layout = gui.add_dropdown("Layout", ("side by side", "overlaid"),
                                                  initial_value="side by side")
                self.dd_layout.on_update(lambda _: self.set_layout(self.dd_layout.value))
            self.cb_follow = gui.add_checkbox(
                "Follow swarm", True,
                hint="Keep the camera on the swarm (your view direction and zoom stay); "
                     "turn off to pan freely.")
            self.cb_trails = gui.add_checkbox("Trails", True)
            self.cb_wind = gui.add_checkbox("Wind at drones", True)
            self.cb_grid = gui.add_checkbox("Wind grid", True)
            self.cb_trails.on_update(lambda _: self._show_trails(self.cb_trails.value))
            has_field = any(layer.source.wind_field is not None for layer in self.layers)
            has_wind = any(layer.source.has_wind for layer in self.layers)
            if has_field:
                note = "Wind grid: the wind field sampled around the swarm."
            elif has_wind:
                note = ("Wind grid: inverse-distance interpolation of the winds logged "
                        "*at the drones*, not the true field.")
            else:
                note = "No wind data in this stream."
            gui.add_markdown(f"<small>{note} Arrows: {self.cfg.wind_scale} m per m/s.</small>")
        if self.compare:
            labels = [f"{layer.name}: {_palette_note(layer)}" for layer in self.layers]
            gui.add_markdown("<small>" + "<br/>".join(labels) + "</small>", order=25)
        options = (tuple(ERROR_CHOICES.values()) if self.formation_known
                   else (ERROR_CHOICES[TRACKING],))
        self.dd_metric = gui.add_dropdown("Error chart", options,
                                          initial_value=ERROR_CHOICES[self.metric], order=29)
        self.dd_metric.on_update(self._on_metric)
        self.dd_rotor = gui.add_dropdown("Rotor speeds of", (ROTOR_ALL,), initial_value=ROTOR_ALL,
                                         order=30)
        self.dd_rotor.on_update(self._on_rotor_choice)
        self.plot_err: Any = None
        self.plot_rms: Any = None
        self.plot_alt: Any = None
        self.plot_rotor: Any = None
        self._err_note: Any = None

    def _show_trails(self, visible: bool) -> None:
        with self._lock:
            for layer in self.layers:
                layer.trails_visible = visible
                if layer.paths is not None:
                    layer.paths.visible = visible

    def _on_slider(self, event: Any) -> None:
        if event.client is not None and self.clock is not None:  # a user, not our own update
            with self._lock:
                self.clock.seek(self.sl_time.value)

    def _on_rotor_choice(self, _: Any) -> None:
        with self._lock:
            self._rotor_choice = self.dd_rotor.value
            self._rotor_rebuild = True

    def _on_metric(self, _: Any) -> None:
        key = next(k for k, v in ERROR_CHOICES.items() if v == self.dd_metric.value)
        self.set_metric(key)

    def set_metric(self, metric: str) -> None:
        """Which error the charts show: :data:`~web.model.FORMATION` (the default) or
        :data:`~web.model.TRACKING`; the swarm RMS follows."""
        if metric not in ERROR_CHOICES:
            raise ValueError(f"metric must be one of {tuple(ERROR_CHOICES)}, got {metric!r}")
        with self._lock:
            if metric != self.metric:
                self.metric = metric
                self._chart_ids = None  # rebuilt (titles) at the next step
            if self.dd_metric.value != ERROR_CHOICES[metric]:
                self.dd_metric.value = ERROR_CHOICES[metric]

    def toggle_play(self) -> None:
        """Play or pause the replay."""
        if self.clock is None:
            return
        with self._lock:
            if self.clock.playing:
                self.clock.pause()
            else:
                self.clock.play()
            self.btn_play.label = "Pause" if self.clock.playing else "Play"

    def set_speed(self, speed: float) -> None:
        """Replay speed (sim seconds per wall second)."""
        if self.clock is not None:
            with self._lock:
                self.clock.set_speed(speed)

    def set_layout(self, layout: str) -> None:
        """Compare mode: ``"side by side"`` (a grid, two columns for up to four runs,
        one formation's width plus a gap apart) or ``"overlaid"``."""
        if layout not in ("overlaid", "side by side"):
            raise ValueError(f"layout must be 'overlaid' or 'side by side', got {layout!r}")
        with self._lock:
            n = len(self.layers)
            cols = max(1, math.ceil(math.sqrt(n)))
            pitch = max(_formation_width(layer.source) for layer in self.layers)
            pitch += self.cfg.side_by_side_gap + 0.5 * self.cfg.drone_size
            overlaid = layout == "overlaid"
            for k, layer in enumerate(self.layers):
                row, col = divmod(k, cols)
                layer.root_frame.position = ((0.0, 0.0, 0.0) if overlaid
                                             else (col * pitch, -row * pitch, 0.0))
                # overlaid, the swarms coincide: one set of drone labels, names stacked
                layer.stack = k if overlaid else 0
                layer.show_drone_labels = not overlaid or k == 0
            self._reframe = True
            self._last_key = self._half_key = None

    # -- the loop

    def current_time(self) -> float | None:
        """Replay time [s], or None for live."""
        return None if self.clock is None else self.clock.t

    def step(self) -> None:
        """One update: poses every call; charts, trails and text every
        ``pose_hz / chart_hz`` calls."""
        with self._lock:
            slow = self._tick % max(1, round(self.cfg.pose_hz / self.cfg.chart_hz)) == 0
            self._tick += 1
            t = self.current_time()
            got = [layer.source.frame(t) for layer in self.layers]
            frames = [f for f in got if f is not None]
            if len(frames) < len(got):
                return
            changed = False
            for layer, f in zip(self.layers, frames, strict=True):
                changed |= layer.ensure_drones(f.drone_ids)
            if changed or self._chart_ids != tuple(layer.ids for layer in self.layers):
                self._rebuild_charts()
            if self._rotor_rebuild:
                self._build_rotor_chart()
                self._last_key = self._half_key = None
            if self.live and not self.camera_set:
                self._set_camera()
            if slow:  # the camera too: it may still be gliding onto a paused swarm
                self._follow(frames)
                for hook in self.frame_hooks:
                    hook(frames[0])
            status = tuple((tuple(f.alive.tolist()), f.leader) for f in frames)
            key = (tuple(f.t for f in frames), status)
            if key == self._last_key:  # a paused replay or a silent bus: nothing more to send
                if slow and self.live:
                    self._update_text(frames, t, full=True)  # says how long it has been silent
                return
            with self.server.atomic():  # one batch per update, however many nodes change
                for layer, f in zip(self.layers, frames, strict=True):
                    layer.update_poses(f, bool(self.cb_wind.value) and layer.source.has_wind)
                if not slow:
                    return
                # charts of errors, trails, labels and time at chart_hz; altitude and rotor
                # charts and the wind grid at half that, on alternate updates
                self._slow_count += 1
                phase = self._slow_count % 2
                hists = [layer.source.history(t, self.cfg.chart_window_s, self.cfg.chart_points)
                         for layer in self.layers]
                self._update_charts(hists, secondary=phase == 0)
                for layer, f, h in zip(self.layers, frames, hists, strict=True):
                    layer.update_trails(h.since(h.t[-1] - self.cfg.trail_s) if len(h.t) else h, f)
                    layer.update_labels(f)
                    if phase == 1:
                        layer.update_wind_grid(f, bool(self.cb_grid.value))
                if key != self._half_key:
                    self._half_key = key
                elif key is not None:
                    self._last_key = key  # both halves were sent for this state
                full = self._slow_count % self.cfg.text_every == 0 or status != self._status
                self._status = status
                self._update_text(frames, t, full)

    def _update_text(self, frames: list[Frame], t: float | None, full: bool) -> None:
        """Time (and the replay slider) always; the other fields if ``full``."""
        f0 = frames[0]
        self.txt_time.value = f"{f0.t:.2f}" + (f" / {self.clock.t_end:.2f}" if self.clock else "")
        if self.clock is not None:
            self.sl_time.value = round(f0.t, 2)
        if not full:
            return
        if self.clock is not None:
            rtf = self.clock.speed if self.clock.playing else 0.0
            self.txt_rtf.value = f"{rtf:.2f}" + ("" if self.clock.playing else " (paused)")
        else:
            now = time.monotonic()
            self._rtf_samples.append((now, f0.t))
            while len(self._rtf_samples) > 2 and now - self._rtf_samples[0][0] > 3.0:
                self._rtf_samples.popleft()
            (w0, s0), (w1, s1) = self._rtf_samples[0], self._rtf_samples[-1]
            self.txt_rtf.value = f"{(s1 - s0) / (w1 - w0):.2f}" if w1 - w0 > 0.2 else "-"
            src = self.layers[0].source
            stale = getattr(src, "seconds_since_last_message", lambda: None)()
            msg = src.stats().describe()
            if stale is not None and stale > 2.0:
                msg = f"silent for {stale:.0f} s | " + msg
            self.txt_msgs.value = msg
        parts = []
        for layer, f in zip(self.layers, frames, strict=True):
            lost = [f"d{d}" for d, a in zip(f.drone_ids, f.alive, strict=True) if not a]
            text = f"{int(f.alive.sum())}/{len(f.alive)} alive, leader d{f.leader}"
            if lost:
                text += ", lost " + " ".join(lost)
            prefix = f"{short_label(layer.source.controller)}: " if self.compare else ""
            parts.append(prefix + text)
        self.txt_drones.value = "; ".join(parts)
        last = []
        for layer in self.layers:
            evs = layer.source.events(t)
            if evs:
                last.append(evs[-1])
        if last:
            self.txt_event.value = max(last, key=lambda e: e.t).describe()

    def start(self) -> SwarmView:
        """Run :meth:`step` at ``pose_hz`` on viser's event loop.

        On the loop, not a thread of its own: the thread that sends an update is the one
        that makes it, so each update wakes one thread instead of two.
        """
        if not self._started:
            self._started = True
            loop = self.server.get_event_loop()
            loop.call_soon_threadsafe(self._on_loop, loop, loop.time())
        return self

    def _on_loop(self, loop: asyncio.AbstractEventLoop, due: float) -> None:
        if self._stop.is_set():
            return
        try:
            self.step()
        except Exception:  # keep serving; the counter shows it
            self.step_errors += 1
            if self.step_errors <= 3:
                log.exception("web view update failed")
        period = 1.0 / self.cfg.pose_hz
        due += period
        if due < loop.time() - period:  # fell behind: do not try to catch up
            due = loop.time()
        loop.call_at(due, self._on_loop, loop, due)

    @property
    def port(self) -> int:
        return self.server.get_port()

    @property
    def url(self) -> str:
        host = self.server.get_host()
        if host in ("0.0.0.0", "::", ""):
            host = "127.0.0.1"
        return f"http://{host}:{self.port}/"

    def close(self) -> None:
        """Stop the loop and the server."""
        self._stop.set()  # the loop's next call returns without rescheduling
        loop = self.server.get_event_loop()
        if self._started and getattr(loop, "_thread_id", None) != threading.get_ident():
            idle = threading.Event()  # set once an update in progress has finished
            with contextlib.suppress(RuntimeError):  # (a loop already closed)
                loop.call_soon_threadsafe(idle.set)
                idle.wait(timeout=5.0)
        self.server.stop()

    def __enter__(self) -> SwarmView:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _formation_width(source: Source) -> float:
    """The widest the formation got, horizontally [m]: the largest diagonal of the
    drones' bounding box at one sample of a replay (a guess for other sources)."""
    state = getattr(source, "state", None)
    if state is None:
        return 5.0
    xy = state[:, :, 0:2]
    with warnings.catch_warnings():  # samples with no finite position
        warnings.simplefilter("ignore", RuntimeWarning)
        width = np.hypot(*(np.nanmax(xy, axis=1) - np.nanmin(xy, axis=1)).T)
    width = width[np.isfinite(width)]
    return float(width.max()) if width.size else 5.0


def _palette_note(layer: SwarmLayer) -> str:
    return " ".join(f"<span style='color:{css_color(layer.color_of(i))}'>d{d}</span>"
                    for i, d in enumerate(layer.ids or layer.source.drone_ids))
