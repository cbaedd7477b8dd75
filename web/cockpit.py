"""The live view's cockpit: run control and actions for a lock-step launch under a gate
(``swarm launch --web --lockstep``; :class:`swarm.link.cockpit.RunControl` does the work).

A "Cockpit" folder holds pause/resume, one-exchange steps and the speed; the run's state,
simulated time and real-time factor; and the actions: lose a drone, throw a gust at a
point clicked in the scene, change the formation's shape. Each action is logged in the
run's ``events.jsonl`` at the tick it takes effect, so the session replays
(``swarm run SCENARIO --events RUN_DIR``).
"""

from __future__ import annotations

import itertools
import threading
from typing import Any

import numpy as np
import viser

from swarm import actions
from swarm.formation import trajectory
from swarm.link.cockpit import SPEEDS, RunControl
from swarm.scenario import Scenario

SPEED_LABELS = {**{f"{x:g}x": x for x in SPEEDS}, "max": None}
STATUS_HZ = 4.0  # how often the status line is rewritten [Hz]


def _speed_label(speed: float | None) -> str:
    return next(k for k, v in SPEED_LABELS.items() if v == speed)


class Cockpit:
    """The cockpit's controls on ``server``'s GUI, acting through ``control``.

    Attributes:
        errors: the last refusal of each kind of action (shown on the page too).
    """

    def __init__(self, server: viser.ViserServer, control: RunControl,
                 scenario: Scenario) -> None:
        self.server, self.control, self.scenario = server, control, scenario
        self.errors: dict[str, str] = {}
        gui = server.gui
        with gui.add_folder("Cockpit", order=8):
            self.md_status = gui.add_markdown("-")
            self.btn_pause = gui.add_button("Pause")
            self.btn_step = gui.add_button("Step one exchange", disabled=True)
            self.dd_speed = gui.add_dropdown("Speed", tuple(SPEED_LABELS),
                                             initial_value=_speed_label(control.speed))
            ids = [str(i) for i in scenario.drone_ids]
            self.dd_lose = gui.add_dropdown("Drone", ids, initial_value=ids[-1])
            self.btn_lose = gui.add_button("Lose this drone")
            self.sl_gust = gui.add_slider("Gust [m/s]", 0.5, 10.0, 0.5, 3.0)
            self.sl_heading = gui.add_slider("Gust heading [deg]", -180.0, 180.0, 15.0, 0.0)
            self.btn_gust = gui.add_button("Gust here (then click the scene)")
            shapes = [*(f"change {k + 1}" for k in range(len(scenario.formation.changes))),
                      *actions.NAMED_SHAPES]
            self.dd_shape = gui.add_dropdown("Shape", tuple(shapes), initial_value=shapes[0])
            self.num_blend = gui.add_number("Blend over [s]", 3.0, min=0.5, max=60.0, step=0.5)
            self.btn_shape = gui.add_button("Change shape")
            self.md_said = gui.add_markdown("")
        self.btn_pause.on_click(lambda _: self.toggle_pause())
        self.btn_step.on_click(lambda _: self.control.step())
        self.dd_speed.on_update(lambda _: self.control.set_speed(SPEED_LABELS[self.dd_speed.value]))
        self.btn_lose.on_click(lambda _: self.lose(int(self.dd_lose.value)))
        self.btn_gust.on_click(lambda _: self.arm_gust())
        self.btn_shape.on_click(lambda _: self.change_shape(self.dd_shape.value,
                                                            float(self.num_blend.value)))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._refresh, name="cockpit", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ controls
    def toggle_pause(self) -> None:
        if self.control.paused:
            self.control.resume()
        else:
            self.control.pause()
        self._show_pause()

    def _show_pause(self) -> None:
        paused = self.control.paused
        self.btn_pause.label = "Resume" if paused else "Pause"
        self.btn_step.disabled = not paused

    def lose(self, drone_id: int) -> None:
        self._act("lose", lambda s, k: actions.lose(k, drone_id))

    def gust_at(self, point: np.ndarray) -> None:
        """A gust front that starts at ``point`` (3,) [m] now, with the sliders' strength
        and heading."""
        strength, heading = float(self.sl_gust.value), float(self.sl_heading.value)
        x, y, z = (float(v) for v in point)
        self._act("gust", lambda s, k: actions.gust(s, k, (x, y, z), heading, strength))

    def arm_gust(self) -> None:
        """The next click in the scene places the gust (on the plane at the formation's
        height)."""
        self.md_said.content = "Click the scene where the gust starts."

        @self.server.scene.on_click()
        def _(event: viser.SceneClickEvent) -> None:
            self.server.scene.remove_click_callback()
            point = self.ground_point(np.asarray(event.ray_origin), np.asarray(event.ray_direction))
            if point is None:
                self.md_said.content = "That click does not meet the formation's plane."
                return
            self.gust_at(point)

    def ground_point(self, origin: np.ndarray, direction: np.ndarray) -> np.ndarray | None:
        """Where a ray from the camera meets the horizontal plane at the plan's height
        now (None: it points away from it)."""
        t = float(self.control.status()["t"])  # type: ignore[arg-type]
        z = float(trajectory.evaluate(self.scenario.trajectory, np.array([t]))[0, 2])
        if abs(direction[2]) < 1e-9:
            return None
        along = (z - origin[2]) / direction[2]
        return None if along <= 0 else origin + along * direction

    def change_shape(self, name: str, duration_s: float) -> None:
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
        rows = offsets.tolist()
        self._act("shape", lambda sc, k: actions.shape(sc, k, rows, duration_s))

    def _act(self, what: str, make: Any) -> None:
        try:
            a = self.control.act(make)
        except ValueError as exc:
            self.errors[what] = str(exc)
            self.md_said.content = f"Refused: {exc}"
            return
        t = a.tick * self.scenario.comm_every * self.scenario.dt_s
        self.md_said.content = f"{a.describe()} at t = {t:.2f} s"

    # ------------------------------------------------------------------ status
    def status_text(self) -> str:
        st = self.control.status()
        rtf = st["real_time_factor"]
        speed = "max" if st["speed"] is None else f"{st['speed']:g}x"
        return (f"**{st['state']}** at t = {st['t']:.2f} s, speed {speed}, "
                f"real-time factor {'-' if rtf is None else f'{rtf:.2f}'}; "
                f"{st['actions']} actions")

    def _refresh(self) -> None:
        while not self._stop.wait(1.0 / STATUS_HZ):
            try:
                self.md_status.content = self.status_text()
                self._show_pause()
            except Exception:  # (the server stopped under us)
                return

    def close(self) -> None:
        self._stop.set()
