"""Helpers for the web view's tests: a synthetic run directory, a synthetic live
publisher, a minimal fake bus, a small scenario for the simulator, and headless-Chromium
utilities.

The synthetic swarm: the leader flies a circle of radius 4 m at 2 m altitude (one lap in
20 s), the followers hold a triangle behind it (offsets in the leader's heading frame),
tracking their references with a small lag and noise. Its run directory carries the
matching ``scenario.toml`` (a circle, offsets in the path frame), so the view can compute
the formation error; only that file uses ``swarm`` (its scenario types).
"""

from __future__ import annotations

import io
import json
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

RADIUS = 4.0  # circle radius [m]
ALTITUDE = 2.0  # flight altitude [m]
LAP_S = 20.0  # time for one lap [s]
OFFSETS = np.array([[0.0, 0.0, 0.0], [-1.5, 1.2, 0.0], [-1.5, -1.2, 0.0]])  # heading frame [m]
HOVER_OMEGA = 420.0  # hover rotor speed [rad/s]
G = 9.81  # [m/s^2]

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--no-sandbox",
    "--disable-quic", "--no-first-run", "--disable-background-networking",
    "--disable-component-update", "--disable-sync", "--disable-extensions",
    "--disable-default-apps", "--mute-audio",
]


def formation_at(t: float | np.ndarray, n: int = 3, noise: float = 0.05, seed: int = 0
                 ) -> dict[str, np.ndarray]:
    """The synthetic swarm at times t.

    Args:
        t: (T,) or scalar time [s].
        n: drones (1..3).
        noise: position noise scale [m] (deterministic in t and seed).
        seed: noise seed.

    Returns:
        ``state (T, n, 12)``, ``reference (T, n, 3)``, ``rotor_speed (T, n, 4)``,
        ``wind (T, n, 3)`` (a leading axis of 1 for a scalar t).
    """
    t = np.atleast_1d(np.asarray(t, dtype=np.float64))
    w = 2 * np.pi / LAP_S  # [rad/s]
    lag = 0.15  # follower tracking lag [s]
    off = OFFSETS[:n]

    def leader(tt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pos = np.stack([RADIUS * np.cos(w * tt), RADIUS * np.sin(w * tt),
                        np.full_like(tt, ALTITUDE)], axis=-1)
        psi = w * tt + np.pi / 2  # heading along the circle
        return pos, psi

    def refs(tt: np.ndarray) -> np.ndarray:
        pos, psi = leader(tt)
        c, s = np.cos(psi)[:, None], np.sin(psi)[:, None]
        world = np.stack([c * off[:, 0] - s * off[:, 1], s * off[:, 0] + c * off[:, 1],
                          np.broadcast_to(off[:, 2], (len(tt), len(off)))], axis=-1)  # (T, n, 3)
        return pos[:, None, :] + world

    ref = refs(t)
    phase = np.arange(n)[None, :, None] * 1.7 + seed
    wobble = noise * np.sin(3.1 * t[:, None, None] + phase + np.arange(3) * 2.1)
    pos = refs(t - lag) + wobble
    pos[:, 0] = ref[:, 0] + wobble[:, 0] * 0.3  # the leader tracks its own path closely
    dt = 1e-3
    vel = (refs(t + dt - lag) - refs(t - dt - lag)) / (2 * dt)
    _, psi = leader(t)
    acc_c = RADIUS * w * w  # centripetal acceleration [m/s^2]
    state = np.zeros((len(t), n, 12))
    state[:, :, 0:3] = pos
    state[:, :, 3:6] = vel
    state[:, :, 6] = 0.02 * np.sin(0.7 * t)[:, None]  # theta pitch [rad]
    state[:, :, 7] = -np.arctan(acc_c / G)  # phi roll into the turn [rad]
    state[:, :, 8] = ((psi + np.pi) % (2 * np.pi) - np.pi)[:, None]  # psi yaw [rad]
    rotor = HOVER_OMEGA + 8 * np.sin(5 * t[:, None, None] + np.arange(4) + phase[..., :1])
    wind = np.stack([2.0 + 0.5 * np.sin(0.5 * t[:, None] + np.arange(n)),
                     0.5 * np.cos(0.3 * t[:, None] + np.arange(n)),
                     0.1 * np.sin(t[:, None] + np.arange(n))], axis=-1)
    return {"state": state, "reference": ref, "rotor_speed": rotor, "wind": wind}


def synthetic_scenario(n: int = 3, duration: float = 20.0, seed: int = 0) -> Any:
    """The ``swarm.scenario.Scenario`` the synthetic swarm flies: a circle of radius
    :data:`RADIUS` at :data:`ALTITUDE` (a lap in :data:`LAP_S`, no ramp), leader 0, the
    followers' offsets :data:`OFFSETS` in the path frame."""
    from swarm.scenario import DroneSpec, Formation, Scenario, Trajectory

    off = OFFSETS.tolist()
    drones = tuple(DroneSpec(id=i, initial_position_m=(RADIUS + off[i][0], off[i][1], ALTITUDE),
                             offset_m=tuple(off[i])) for i in range(n))
    return Scenario(
        name="synthetic_circle", duration_s=duration, drones=drones, seed=seed,
        trajectory=Trajectory(kind="circle", position_m=(0.0, 0.0, ALTITUDE),
                              radius_m=RADIUS, period_s=LAP_S, start_s=0.0, ramp_s=0.0),
        formation=Formation(leader=0, edges=tuple((i, 0) for i in range(1, n)),
                            frame="path"))


def write_run_dir(path: Path, *, n: int = 3, duration: float = 20.0, rate: float = 50.0,
                  controller: str = "consensus_ladrc", seed: int = 0, noise: float = 0.05,
                  lose: tuple[int, float] | None = None, with_alive: bool = True,
                  edges: list[list[int]] | None = None, scenario: bool = True) -> Path:
    """Write a synthetic run directory.

    Args:
        path: the directory (created).
        n: drones (ids 0..n-1, leader 0).
        duration: logged time [s].
        rate: logging rate [Hz].
        controller: the manifest's controller name.
        seed: noise seed.
        noise: position noise scale [m].
        lose: ``(drone_id, t)``: that drone dies at t (alive False, falls, an event).
        with_alive: write the ``alive`` array.
        edges: manifest edges (None: omitted, the view's default rule applies).
        scenario: write ``scenario.toml`` (:func:`synthetic_scenario`).

    Returns:
        ``path``.
    """
    path.mkdir(parents=True, exist_ok=True)
    t = np.arange(0.0, duration + 1e-9, 1.0 / rate)
    data = formation_at(t, n, noise, seed)
    alive = np.ones((len(t), n), dtype=bool)
    events = [{"t": 0.0, "wall": 1.7e9, "kind": "start", "detail": f"{n} drones"}]
    if lose is not None:
        drone, t_lost = lose
        dead = t >= t_lost
        alive[dead, drone] = False
        k0 = int(np.argmax(dead))
        fall = np.clip(ALTITUDE - 0.5 * G * (t[dead] - t[k0]) ** 2, 0.0, None)
        data["state"][dead, drone, 0:3] = data["state"][k0, drone, 0:3]
        data["state"][dead, drone, 2] = fall
        data["rotor_speed"][dead, drone] = 0.0
        events.append({"t": float(t_lost), "wall": 1.7e9 + t_lost, "kind": "drone_lost",
                       "drone_id": drone, "detail": "liveliness lost"})
    events.append({"t": float(t[-1]), "wall": 1.7e9 + t[-1], "kind": "stop", "detail": "done"})
    arrays = dict(t=t, drone_ids=np.arange(n), disturbance_estimate=np.zeros((len(t), n, 4)),
                  **data)
    if with_alive:
        arrays["alive"] = alive
    np.savez_compressed(path / "trajectory.npz", **arrays)
    manifest: dict[str, Any] = {"scenario": "synthetic_circle", "controller": controller,
                                "seed": seed, "leader": 0}
    if edges is not None:
        manifest["edges"] = edges
    (path / "manifest.json").write_text(json.dumps(manifest, indent=2))
    (path / "events.jsonl").write_text("".join(json.dumps(e) + "\n" for e in events))
    if scenario:
        from swarm.scenario import scenario_to_toml

        (path / "scenario.toml").write_text(scenario_to_toml(
            synthetic_scenario(n, round(float(t[-1]), 3), seed)))
    return path


COMPARE_NOISE = {"consensus_ladrc": 0.04, "decentralised_pd": 0.25,
                 "decentralised_ladrc": 0.12, "consensus_pd": 0.18}
"""The synthetic compare runs' noise [m], by controller (PD noisier than LADRC)."""


def write_compare_dir(path: Path, duration: float = 20.0) -> Path:
    """A compare run directory of the 2 x 2 design: the same flight four times, with
    :data:`COMPARE_NOISE`, in ``swarm.analysis.compare.CONTROLLERS`` order."""
    for k, (name, noise) in enumerate(COMPARE_NOISE.items()):
        write_run_dir(path / name, controller=name, noise=noise, seed=k, duration=duration)
    (path / "compare.json").write_text(json.dumps(
        {"scenario": "synthetic_circle", "runs": list(COMPARE_NOISE)}))
    return path


SMALL_PATH_SCENARIO = """\
# Three drones in a triangle, offsets in the path frame, along an L of waypoints
# (18 m in about 8 s): the formation turns with the path at the corner.
name = "web_small_path"
duration_s = {duration}
dt_s = 0.002
log_hz = 50.0
comm_hz = 50.0
seed = 3

[trajectory]
kind = "waypoints"
waypoints_m = [[0.0, 0.0, 2.0], [12.0, 0.0, 2.0], [12.0, 6.0, 2.0]]
speed_mps = 3.0
start_s = 0.5

[formation]
leader = 0
edges = [[1, 0], [2, 0]]
frame = "path"

[[drone]]
id = 0
initial_position_m = [0.0, 0.0, 2.0]

[[drone]]
id = 1
initial_position_m = [-1.2, 1.0, 2.0]
offset_m = [-1.2, 1.0, 0.0]

[[drone]]
id = 2
initial_position_m = [-1.2, -1.0, 2.0]
offset_m = [-1.2, -1.0, 0.0]
"""
"""A small scenario for ``swarm run`` / ``swarm.analysis.compare.compare`` (format with
``duration``)."""


# ---------------------------------------------------------------------------------------
# Live


class SyntheticWind:
    """A wind field for live tests: 2 m/s along +x with a slow gust and a little shear."""

    def velocity(self, t: float, positions: np.ndarray) -> np.ndarray:
        """(M, 3) air velocity [m/s] at (M, 3) positions [m]."""
        p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
        gust = 0.6 * np.sin(0.4 * t + 0.3 * p[:, 0])
        return np.column_stack([2.0 + gust + 0.2 * p[:, 2], 0.4 * np.cos(0.3 * t + 0.2 * p[:, 1]),
                                np.zeros(len(p))])


@dataclass(frozen=True)
class FakeStateMessage:
    """The fields of ``swarm.link.messages.StateMessage`` the view reads, unvalidated (so a
    test can hand the view a malformed one)."""

    run_id: str
    drone_id: int
    tick: int
    t: float
    state: np.ndarray
    disturbance: np.ndarray
    reference: np.ndarray
    rotor_speed: np.ndarray
    flags: int = 0


class FakeBus:
    """A bus with only what the view uses: ``subscribe_states`` and ``watch_alive``."""

    def __init__(self, run_id: str = "test") -> None:
        self.run_id = run_id
        self._states: list[Callable[[Any], None]] = []
        self._alive: list[Callable[[int, bool], None]] = []
        self.sent = 0

    def subscribe_states(self, callback: Callable[[Any], None]) -> None:
        self._states.append(callback)

    def watch_alive(self, callback: Callable[[int, bool], None]) -> None:
        self._alive.append(callback)

    def stats(self) -> dict[str, int]:
        return {"sent": self.sent}

    def publish_state(self, msg: Any) -> None:
        self.sent += 1
        for cb in list(self._states):
            cb(msg)

    def set_alive(self, drone_id: int, alive: bool) -> None:
        for cb in list(self._alive):
            cb(drone_id, alive)


def make_message(run_id: str, drone_id: int, tick: int, t: float, sample: dict[str, np.ndarray],
                 i: int, leader: bool) -> Any:
    """A ``swarm.link.messages.StateMessage`` of drone ``i`` of a synthetic sample."""
    from swarm.link.messages import StateMessage

    return StateMessage(run_id=run_id, drone_id=drone_id, tick=tick, t=t,
                        state=sample["state"][0, i], disturbance=np.zeros(4),
                        reference=sample["reference"][0, i],
                        rotor_speed=sample["rotor_speed"][0, i], flags=1 if leader else 0)


class Publisher:
    """Publishes the synthetic 3-drone formation from a thread at ``rate`` Hz, in real time.

    Args:
        publish: ``publish(drone_index, msg)``, called for each drone each tick.
        run_id: the messages' run id.
        n: drones.
        rate: publishing rate [Hz].
        drop_every: skip every k-th tick of drone 1 (0: never), to exercise the counters.
    """

    def __init__(self, publish: Callable[[int, Any], None], run_id: str = "webtest",
                 n: int = 3, rate: float = 30.0, drop_every: int = 0) -> None:
        self.publish, self.run_id, self.n, self.rate = publish, run_id, n, rate
        self.drop_every = drop_every
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="publisher", daemon=True)
        self.ticks = 0
        self.silenced: set[int] = set()

    def start(self) -> Publisher:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)

    def _run(self) -> None:
        t0 = time.monotonic()
        k = 0
        while not self._stop.is_set():
            t = k / self.rate
            sample = formation_at(t, self.n)
            for i in range(self.n):
                if i in self.silenced:
                    continue
                if self.drop_every and i == 1 and k % self.drop_every == self.drop_every - 1:
                    continue
                self.publish(i, make_message(self.run_id, i, k, t, sample, i, i == 0))
            self.ticks = k = k + 1
            self._stop.wait(max(0.0, t0 + k / self.rate - time.monotonic()))


# ---------------------------------------------------------------------------------------
# Browser


def launch_browser(playwright: Any) -> Any:
    """Headless Debian Chromium with software WebGL and no background networking."""
    return playwright.chromium.launch(executable_path=CHROMIUM, headless=True,
                                      args=CHROMIUM_ARGS)


def gui_input(page: Any, label: str) -> Any:
    """The input of the viser GUI field labelled ``label`` (its label's ``for`` does not
    name the input, so ``get_by_label`` cannot find it)."""
    return page.locator(f"xpath=//label[text()='{label}']/ancestor::div[.//input][1]"
                        "//input[not(@type='hidden')]")


def poll(fn: Callable[[], Any], page: Any, deadline_s: float, interval_ms: int = 500,
         what: str = "condition") -> Any:
    """Call ``fn`` until it returns something truthy, waiting with ``page`` (so its
    events run); raise AssertionError with ``what`` after ``deadline_s``."""
    end = time.monotonic() + deadline_s
    last: Any = None
    while True:
        try:
            last = fn()
        except Exception as exc:  # e.g. an element not yet there
            last = exc
        if last and not isinstance(last, Exception):
            return last
        if time.monotonic() > end:
            raise AssertionError(f"timed out after {deadline_s} s waiting for {what}: {last!r}")
        page.wait_for_timeout(interval_ms)


def open_view(page: Any, url: str, deadline_s: float = 90.0) -> None:
    """Load the viser page and wait for the scene canvas; close the WebGL notice."""
    page.goto(url, wait_until="domcontentloaded", timeout=deadline_s * 1000)
    page.wait_for_selector('canvas[data-engine^="three.js"]', timeout=deadline_s * 1000)
    page.wait_for_selector(".uplot", timeout=deadline_s * 1000)
    for button in page.locator(".mantine-Notification-closeButton").all():
        try:
            button.click(timeout=2000)
        except Exception:  # the notice may have closed itself
            pass


def scene_region(page: Any) -> dict[str, float]:
    """The part of the canvas left of the control panel (a playwright clip)."""
    box = page.locator('canvas[data-engine^="three.js"]').bounding_box()
    right = page.evaluate("""() => Math.min(...[...document.querySelectorAll('.uplot')]
                                .map(e => e.getBoundingClientRect().left))""")
    width = min(box["width"], float(right) - box["x"] - 30) if right else box["width"] * 0.6
    return {"x": box["x"], "y": box["y"] + 60, "width": width, "height": box["height"] - 120}


def scene_pixels(page: Any) -> np.ndarray:
    """(H, W, 3) float RGB in [0, 1] of :func:`scene_region`, from a screenshot."""
    import matplotlib.image

    png = page.screenshot(clip=scene_region(page))
    return matplotlib.image.imread(io.BytesIO(png), format="png")[:, :, :3]


def colored_fraction(rgb: np.ndarray) -> float:
    """Share of pixels with a saturated colour (drones, not the grey grid or white)."""
    return float(np.mean(rgb.max(axis=2) - rgb.min(axis=2) > 0.25))


def uplot_summary(page: Any) -> list[dict[str, Any]]:
    """Every uPlot chart on the page: title, series labels, and per-series data counts.

    Reads viser's ``window.__viserTestpoints.uplots`` (the live uPlot instances); falls
    back to the DOM legend (labels only) if that is absent.
    """
    return page.evaluate("""() => {
      const reg = (window.__viserTestpoints || {}).uplots;
      if (reg && Object.keys(reg).length) {
        return Object.values(reg).map(({chart}) => ({
          title: ((chart.root && chart.root.querySelector('.u-title')) || {}).textContent || '',
          labels: chart.series.map(s => s.label),
          counts: chart.data.map(a => a ? a.length : 0),
          finite: chart.data.map(a => a ? Array.from(a).filter(Number.isFinite).length : 0),
          last: chart.data.map(a => a && a.length ? a[a.length - 1] : null),
        }));
      }
      return [...document.querySelectorAll('.uplot')].map(el => ({
        title: (el.querySelector('.u-title') || {}).textContent || '',
        labels: [...el.querySelectorAll('.u-legend .u-series .u-label')].map(e => e.textContent),
        counts: [], finite: [], last: [],
      }));
    }""")


def scene_node_props(page: Any, name: str) -> dict[str, Any]:
    """The props of a scene node as the client holds them (viser's
    ``window.__viserSceneTree``); empty if the node is unknown."""
    return page.evaluate("""(name) => {
      const tree = window.__viserSceneTree;
      const node = tree ? tree.getState()[name] : undefined;
      const props = (node && node.message && node.message.props) || {};
      const out = {};
      for (const [k, v] of Object.entries(props)) {
        out[k] = ArrayBuffer.isView(v) ? Array.from(v) : v;
      }
      return out;
    }""", name) or {}


def save_screenshot(page: Any, path: Path) -> Path:
    """Save the whole page (scene and panel) as a PNG, without the software-WebGL notice."""
    path.parent.mkdir(parents=True, exist_ok=True)
    page.add_style_tag(content=".mantine-Notification-root { display: none !important; }")
    page.wait_for_timeout(500)
    page.screenshot(path=str(path))
    return path
