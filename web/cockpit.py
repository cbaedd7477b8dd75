"""The live view's cockpit: run control and actions for a lock-step launch under a gate
(``swarm launch --web --lockstep``; :class:`swarm.link.cockpit.RunControl` does the work).

Each browser gets its own "Cockpit" folder: pause/resume, one-exchange steps and the
speed; the run's state, simulated time and real-time factor; and the actions: lose a
drone, throw a gust at a point clicked in the scene, change the formation's shape. Each
action is logged in the run's ``events.jsonl`` at the tick it takes effect, so the
session replays (``swarm run SCENARIO --events RUN_DIR``).

With a control token (``--web-control token``) a browser must give it before its
controls work: until then they are shown disabled, and a message that acts anyway (a
page that enables its buttons, a hand-made websocket message: viser does not check that
a button is enabled) is refused and counted in :attr:`Cockpit.refused`. The check is
here, on the server, for every control and for the steering gizmo.
"""

from __future__ import annotations

import itertools
import secrets
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import viser

from swarm import actions
from swarm.formation import consensus, trajectory
from swarm.link.cockpit import SPEEDS, RunControl
from swarm.link.messages import LinkReport
from swarm.scenario import Scenario

SPEED_LABELS = {**{f"{x:g}x": x for x in SPEEDS}, "max": None}
STATUS_HZ = 4.0  # how often the status lines are rewritten [Hz]


def _speed_label(speed: float | None) -> str:
    return next(k for k, v in SPEED_LABELS.items() if v == speed)


@dataclass
class _Controls:
    """One browser's cockpit handles."""

    status: Any
    said: Any
    drone: Any  # the drone dropdown: the one inspected (and lost by the button)
    detail: Any
    pause: Any
    step: Any
    unlock: Any  # None without a token
    acting: list[Any]  # every handle that acts (disabled until the token is given)


class Cockpit:
    """The cockpit's controls on every browser of ``server``, acting through
    ``control``.

    Args:
        server: the view's viser server.
        control: the launch's gate.
        scenario: the launch's scenario.
        token: the control token a browser must give first (None: every browser acts).
        view: the live view (its source and drones: the drone panel, a click on a drone
            selects it).

    Attributes:
        refused: control messages refused, from browsers without the token.
        errors: the actions the run refused, why (each shown on the page that asked).
    """

    def __init__(self, server: viser.ViserServer, control: RunControl, scenario: Scenario,
                 token: str | None = None, view: Any = None) -> None:
        self.server, self.control, self.scenario, self.token = server, control, scenario, token
        # The view (a web.view.SwarmView): its live source for the drone panel, and its
        # drones to click; None: no panel.
        self.source = None if view is None else view.source
        if view is not None and view.layers:
            view.layers[0].on_drone_click = self.select
        g = consensus.build_graph(scenario)
        ids = scenario.drone_ids
        self._talkers = {ids[i]: sorted(ids[j] for j in consensus.talkers(g, i))
                         for i in range(len(ids))}
        self.refused = 0
        self.errors: list[str] = []
        self._clients: dict[int, _Controls] = {}
        self._allowed: set[int] = set()
        self._lock = threading.Lock()
        server.on_client_connect(self._connect)
        server.on_client_disconnect(self._disconnect)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._refresh, name="cockpit", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ who may act
    def allowed(self, client_id: int | None) -> bool:
        """Whether the browser ``client_id`` may act; counts a refusal if not."""
        with self._lock:
            if self.token is None or client_id in self._allowed:
                return True
            self.refused += 1
            return False

    def _guarded(self, act: Callable[[Any], None]) -> Callable[[Any], None]:
        def run(event: Any) -> None:
            if self.allowed(getattr(event, "client_id", None)):
                act(event)
            elif (c := self._clients.get(event.client_id)) is not None:
                c.said.content = "Refused: give the control token first."
        return run

    def unlock(self, client_id: int, given: str) -> bool:
        """Let browser ``client_id`` act if ``given`` is the token."""
        ok = self.token is None or secrets.compare_digest(given.strip(), self.token)
        c = self._clients.get(client_id)
        if ok:
            with self._lock:
                self._allowed.add(client_id)
        else:
            with self._lock:
                self.refused += 1
        if c is not None:
            for h in c.acting:
                h.disabled = not ok
            c.step.disabled = not (ok and self.control.paused)
            c.said.content = "Controls unlocked." if ok else "Wrong token."
        return ok

    # ------------------------------------------------------------------ one browser
    def _connect(self, client: viser.ClientHandle) -> None:
        gui, s = client.gui, self.scenario
        locked = self.token is not None
        with gui.add_folder("Cockpit", order=8):
            status = gui.add_markdown(self.status_text())
            if locked:
                txt_token = gui.add_text("Control token", "")
                btn_unlock = gui.add_button("Unlock controls")
            pause = gui.add_button("Resume" if self.control.paused else "Pause",
                                   disabled=locked)
            step = gui.add_button("Step one exchange", disabled=True)
            offered = tuple(k for k, v in SPEED_LABELS.items() if v in self.control.speeds)
            speed = gui.add_dropdown("Speed", offered, disabled=locked,
                                     initial_value=_speed_label(self.control.speed))
            ids = [str(i) for i in s.drone_ids]
            lose_id = gui.add_dropdown("Drone", ids, initial_value=ids[-1],
                                       hint="or click a drone in the scene")
            detail = gui.add_markdown("")
            lose = gui.add_button("Lose this drone", disabled=locked)
            strength = gui.add_slider("Gust [m/s]", 0.5, 10.0, 0.5, 3.0, disabled=locked)
            aim = gui.add_checkbox("Aim the gust at the drones", True, disabled=locked)
            heading = gui.add_slider("Gust heading [deg]", -180.0, 180.0, 15.0, 0.0,
                                     disabled=locked)
            gust = gui.add_button("Gust here (then click the scene)", disabled=locked)
            names = [*(f"change {k + 1}" for k in range(len(s.formation.changes))),
                     *actions.NAMED_SHAPES]
            shape_name = gui.add_dropdown("Shape", tuple(names), initial_value=names[0],
                                          disabled=locked)
            blend = gui.add_number("Blend over [s]", 3.0, min=0.5, max=60.0, step=0.5,
                                   disabled=locked)
            shape = gui.add_button("Change shape", disabled=locked)
            said = gui.add_markdown("")
        c = _Controls(status, said, lose_id, detail, pause, step,
                      btn_unlock if locked else None,
                      [pause, speed, lose, strength, aim, heading, gust, shape_name, blend,
                       shape])
        self._clients[client.client_id] = c
        if locked:
            def unlock(_: Any) -> None:
                self.unlock(client.client_id, txt_token.value)

            btn_unlock.on_click(unlock)
        pause.on_click(self._guarded(lambda e: self.toggle_pause()))
        step.on_click(self._guarded(lambda e: self.control.step()))
        speed.on_update(self._guarded(
            lambda e: self.control.set_speed(SPEED_LABELS[speed.value])))
        lose.on_click(self._guarded(lambda e: self.lose(int(lose_id.value), said)))
        gust.on_click(self._guarded(lambda e: self.arm_gust(
            client, float(strength.value), None if aim.value else float(heading.value), said)))
        shape.on_click(self._guarded(lambda e: self.change_shape(
            shape_name.value, float(blend.value), said)))

    def _disconnect(self, client: viser.ClientHandle) -> None:
        self._clients.pop(client.client_id, None)
        with self._lock:
            self._allowed.discard(client.client_id)

    def select(self, client_id: int, drone_id: int) -> None:
        """A browser clicked drone ``drone_id``: its panel shows it (watching is free: no
        token needed)."""
        c = self._clients.get(client_id)
        if c is not None and str(drone_id) in c.drone.options:
            c.drone.value = str(drone_id)
            c.detail.content = self.detail_text(drone_id)

    def detail_text(self, drone_id: int) -> str:
        """The drone panel: what the view last heard from ``drone_id``."""
        lead = drone_id == self.scenario.formation.leader
        role = "the scenario's leader" if lead else (
            f"hears {', '.join(f'd{j}' for j in self._talkers.get(drone_id, [])) or 'nobody'}")
        d = None if self.source is None else self.source.drone_detail(drone_id)
        if d is None:
            return f"**d{drone_id}** ({role}): nothing heard yet"

        def vec(v: Any, fmt: str = "{:.2f}") -> str:
            return "(" + ", ".join(fmt.format(x) for x in v) + ")"

        est = "not sent" if d["estimate"] is None else vec(d["estimate"], "{:.3g}")
        age = "-" if d["age_s"] is None else f"{1000 * d['age_s']:.0f} ms"
        return "  \n".join([
            f"**d{drone_id}** ({role}), {'alive' if d['alive'] else 'lost'}, "
            f"t = {d['t']:.2f} s (tick {d['tick']})",
            f"position {vec(d['position'])} m, reference {vec(d['reference'])} m, "
            f"error {d['tracking_error']:.3f} m",
            f"rotors {vec(d['rotor_speed'], '{:.0f}')} rad/s",
            f"LESO estimates (z, pitch, roll, yaw) {est}",
            f"flags {', '.join(d['flags']) or 'none'}",
            f"its states heard here: {d['received']}; age of information {age}",
            *link_lines(d["link"], self.scenario.comm_hz)])

    # ------------------------------------------------------------------ controls
    def toggle_pause(self) -> None:
        if self.control.paused:
            self.control.resume()
        else:
            self.control.pause()
        self._show_pause()

    def _show_pause(self) -> None:
        paused = self.control.paused
        for cid, c in list(self._clients.items()):
            c.pause.label = "Resume" if paused else "Pause"
            c.step.disabled = not paused or (self.token is not None
                                             and cid not in self._allowed)

    def lose(self, drone_id: int, said: Any = None) -> None:
        self._act(lambda s, k: actions.lose(k, drone_id), said)

    def gust_at(self, point: np.ndarray, strength_mps: float, heading_deg: float | None,
                said: Any = None) -> None:
        """A gust front that starts at ``point`` (3,) [m] now, travelling toward
        ``heading_deg`` (None: toward the drones, as the view last saw them)."""
        x, y, z = (float(v) for v in point)
        if heading_deg is None:
            heading_deg = self._heading_to_drones(np.array([x, y]))
        self._act(lambda s, k: actions.gust(s, k, (x, y, z), heading_deg, strength_mps), said)
        if self.source is not None and hasattr(self.source, "set_wind_field"):
            from swarm.model.wind import WindField  # (the view shows the gust too)

            flown = self.control.flown
            self.source.set_wind_field(WindField(flown.wind, flown.seed))

    def _heading_to_drones(self, xy: np.ndarray) -> float:
        """The heading [deg] from ``xy`` to the centre of the drones the view shows (0
        when it shows none, or they are there)."""
        frame = None if self.source is None else self.source.frame()
        if frame is None or not len(frame.alive_positions):
            return 0.0
        d = frame.alive_positions[:, 0:2].mean(axis=0) - xy
        return float(np.degrees(np.arctan2(d[1], d[0]))) if np.hypot(*d) > 1e-6 else 0.0

    def arm_gust(self, client: viser.ClientHandle, strength_mps: float,
                 heading_deg: float | None, said: Any) -> None:
        """The browser's next click in the scene places the gust (on the plane at the
        formation's height)."""
        said.content = "Click the scene where the gust starts."

        @client.scene.on_click()
        def _(event: viser.SceneClickEvent) -> None:
            client.scene.remove_click_callback()
            point = self.ground_point(np.asarray(event.ray_origin),
                                      np.asarray(event.ray_direction))
            if point is None:
                said.content = "That click does not meet the formation's plane."
                return
            self.gust_at(point, strength_mps, heading_deg, said)

    def ground_point(self, origin: np.ndarray, direction: np.ndarray) -> np.ndarray | None:
        """Where a ray from the camera meets the horizontal plane at the plan's height
        now (None: it points away from it)."""
        t = float(self.control.status()["t"])  # type: ignore[arg-type]
        z = float(trajectory.evaluate(self.scenario.trajectory, np.array([t]))[0, 2])
        if abs(direction[2]) < 1e-9:
            return None
        along = (z - origin[2]) / direction[2]
        return None if along <= 0 else origin + along * direction

    def change_shape(self, name: str, duration_s: float, said: Any = None) -> None:
        """Blend to one of the scenario's changes (``change K``) or a named shape laid out
        from the drones, as far apart as the scenario's closest pair."""
        s = self.scenario
        if name.startswith("change "):
            offsets = np.asarray(s.formation.changes[int(name.split()[1]) - 1].offsets_m)
        else:
            start = np.array([d.offset_m for d in s.drones], dtype=np.float64)
            gaps = [float(np.linalg.norm(a - b)) for a, b in itertools.combinations(start, 2)]
            spacing = min((g for g in gaps if g > 0), default=2.0)
            offsets = actions.named_shape(name, len(s.drones), s.leader_index, spacing,
                                          start[s.leader_index])
        self._act(lambda sc, k: actions.shape(sc, k, offsets, duration_s), said)

    def _act(self, make: Any, said: Any) -> None:
        try:
            a = self.control.act(make)
        except ValueError as exc:
            self.errors.append(str(exc))
            text = f"Refused: {exc}"
        else:
            t = a.tick * self.scenario.comm_every * self.scenario.dt_s
            text = f"{a.describe()} at t = {t:.2f} s"
        if said is not None:
            said.content = text

    # ------------------------------------------------------------------ status
    def status_text(self) -> str:
        st = self.control.status()
        rtf = st["real_time_factor"]
        speed = "max" if st["speed"] is None else f"{st['speed']:g}x"
        refused = f", {self.refused} refused" if self.refused else ""
        return (f"**{st['state']}** at t = {st['t']:.2f} s, speed {speed}, "
                f"real-time factor {'-' if rtf is None else f'{rtf:.2f}'}; "
                f"{st['actions']} actions{refused}")

    def _refresh(self) -> None:
        while not self._stop.wait(1.0 / STATUS_HZ):
            try:
                text = self.status_text()
                for c in list(self._clients.values()):
                    c.status.content = text
                    c.detail.content = self.detail_text(int(c.drone.value))
                self._show_pause()
            except Exception:  # (the server stopped under us)
                return

    def close(self) -> None:
        self._stop.set()


def link_lines(link: LinkReport | None, comm_hz: float) -> list[str]:
    """The drone panel's lines of a drone's own account of its link (its newest
    :class:`LinkReport`): what it sent, and of each drone it hears, the states it took
    and how old the newest it flew on was (its age of information) [ms]."""
    if link is None:
        return ["its own link report: none yet"]
    heard = []
    for i, n, _flown in link.heard:
        ticks = link.age_ticks(i)
        age = "not flown on" if ticks is None else f"{1000 * ticks / comm_hz:.0f} ms old"
        heard.append(f"d{i} {n} ({age})")
    return [f"it sent {link.sent} states ({link.resends} re-sends) by tick {link.tick}",
            f"it took: {', '.join(heard) or 'nothing'}"]
