"""The web view's served page in headless Chromium (``browser``; skipped when
/usr/bin/chromium is absent): a replay, a live feed, ``swarm launch --web`` end to end,
and formation_v0's ``render_mode="human"``.

The live page uses ``swarm.link.transport.InProcessHub`` for its feed when that module is
importable, else the minimal :class:`web_helpers.FakeBus`. Set
``SWARM_UPDATE_SCREENSHOT=1`` to rewrite ``docs/live-view.png`` (it is also written when
missing).
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import web_helpers as wh

from web.live import LiveSource
from web.replay import ReplaySource
from web.scene import DEAD_COLOR

REPO = Path(__file__).resolve().parents[1]
SCREENSHOT = REPO / "docs" / "live-view.png"

pytestmark = pytest.mark.browser


def _centroid(frame: Any) -> np.ndarray:
    return frame.alive_positions.mean(axis=0)


@pytest.fixture(scope="module")
def browser() -> Any:
    if not Path(wh.CHROMIUM).exists():
        pytest.skip(f"{wh.CHROMIUM} is absent: the browser tests need Debian's chromium")
    sync_api = pytest.importorskip("playwright.sync_api")
    with sync_api.sync_playwright() as pw:
        b = wh.launch_browser(pw)
        yield b
        b.close()


def _check_page(page: Any, url: str, n_drones: int, title: str = "Formation error [m]"
                ) -> None:
    """The checks shared by the replay and live pages."""
    wh.open_view(page, url)
    wh.poll(lambda: wh.colored_fraction(wh.scene_pixels(page)) > 0.002, page, 90,
            what="coloured drone pixels in the three.js canvas")

    def error_chart() -> dict[str, Any] | None:
        charts = {c["title"]: c for c in wh.uplot_summary(page)}
        c = charts.get(title)
        labels = [f"d{i}" for i in range(n_drones)]
        if c and c["labels"][1:1 + n_drones] == labels and len(charts) >= 3 and all(
                n > 10 for n in c["finite"][1:]):
            return c
        return None

    chart = wh.poll(error_chart, page, 60, what=f"a series per drone in {title!r}, with data")
    assert chart["labels"][1 + n_drones:] == ["swarm RMS"]
    first = wh.scene_pixels(page)

    def moved() -> float:
        diff = float(np.abs(wh.scene_pixels(page) - first).mean())
        return diff if diff > 0.002 else 0.0

    wh.poll(moved, page, 60, interval_ms=1500, what="the drones to move between screenshots")


@pytest.mark.slow
def test_replay_page_in_browser(browser: Any, tmp_path: Path) -> None:
    from web.app import serve

    view = serve(ReplaySource(wh.write_run_dir(tmp_path / "run")))
    page = browser.new_page(viewport={"width": 1280, "height": 800})
    try:
        _check_page(page, view.url, 3)
        assert view.step_errors == 0
    finally:
        page.close()
        view.close()


def _assert_framed(client: Any, frame: Any) -> None:
    """Every alive drone inside the client's vertical field of view, and the swarm not a
    speck in it."""
    look, pos = np.array(client.camera.look_at), np.array(client.camera.position)
    axis = (look - pos) / np.linalg.norm(look - pos)
    rays = frame.alive_positions - pos
    angles = np.arccos(np.clip(rays @ axis / np.linalg.norm(rays, axis=1), -1, 1))
    half = 0.5 * client.camera.fov
    assert angles.max() < 0.9 * half, (angles, half)
    assert angles.max() > 0.1 * half, (angles, half)


@pytest.mark.slow
def test_camera_follows_the_swarm_in_browser(browser: Any, swarm_run: Path) -> None:
    """A replay of a run that moves > 10 m: the browser's camera looks at the swarm's
    centroid at two times, framing it; a user's drag turns the view and following keeps
    the new direction and distance."""
    from web.app import serve

    src = ReplaySource(swarm_run)
    t1, t2 = 1.0, src.t_end - 0.5
    assert np.linalg.norm(_centroid(src.frame(t2)) - _centroid(src.frame(t1))) > 10.0
    view = serve(src, playing=False)
    page = browser.new_page(viewport={"width": 1280, "height": 800})
    try:
        wh.open_view(page, view.url)
        client = wh.poll(lambda: next(iter(view.server.get_clients().values()), None), page,
                         60, what="the browser to connect")

        def camera() -> tuple[np.ndarray, np.ndarray]:  # as the browser last reported it
            return np.array(client.camera.look_at), np.array(client.camera.position)

        def settle_at(t: float) -> tuple[np.ndarray, np.ndarray]:
            with view._lock:
                view.clock.seek(t)
            centre = _centroid(src.frame(t))

            def on_swarm() -> Any:  # (a paused replay: the glide converges)
                look, pos = camera()
                return np.linalg.norm(look - centre) < 0.05 and (look, pos)

            return wh.poll(on_swarm, page, 60, what=f"the camera on the centroid at t={t}")

        look1, pos1 = settle_at(t1)
        _assert_framed(client, src.frame(t1))
        box = wh.scene_region(page)
        x0, y0 = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
        page.mouse.move(x0, y0)
        page.mouse.down()
        page.mouse.move(x0 + 160, y0 + 30, steps=10)
        page.mouse.up()

        last = [pos1 - look1]

        def turned() -> Any:  # orbiting about the look-at, and come to rest (damping)
            look, pos = camera()
            back = pos - look
            still = np.linalg.norm(back - last[0]) < 1e-3  # since the last poll
            last[0] = back
            return (np.linalg.norm(back - (pos1 - look1)) > 0.3 and still
                    and np.linalg.norm(look - look1) < 0.05 and (look, pos))

        look_d, pos_d = wh.poll(turned, page, 30, what="the drag to turn the camera")
        look2, pos2 = settle_at(t2)
        np.testing.assert_allclose(pos2 - look2, pos_d - look_d, atol=0.05)  # kept the user's
        _assert_framed(client, src.frame(t2))
        assert view.step_errors == 0
    finally:
        page.close()
        view.close()


def _live_feed() -> tuple[Any, Any, Any]:
    """(viewer bus, publish(i, msg), kill(i)), over InProcessHub when it exists."""
    try:
        from swarm.link.transport import InProcessHub
    except ImportError:
        bus = wh.FakeBus("webtest")
        return bus, lambda i, m: bus.publish_state(m), lambda i: bus.set_alive(i, False)
    hub = InProcessHub()
    viewer = hub.bus("webtest")
    drones = [hub.bus("webtest") for _ in range(3)]
    for i, b in enumerate(drones):
        b.declare_alive(i)
    return viewer, lambda i, m: drones[i].publish_state(m), lambda i: drones[i].close()


@pytest.mark.slow
def test_live_page_in_browser(browser: Any) -> None:
    from web.app import serve

    bus, publish, kill = _live_feed()
    source = LiveSource(bus, controller="consensus_ladrc", wind_field=wh.SyntheticWind())
    publisher = wh.Publisher(publish, run_id="webtest", rate=30.0, drop_every=15).start()
    view = serve(source)
    page = browser.new_page(viewport={"width": 1280, "height": 800})
    try:
        # no scenario given: the live chart can only show, and says it shows, |p - r|
        _check_page(page, view.url, 3,
                    "Tracking error ‖p − r‖ [m] (no scenario: formation error unknown)")
        assert source.stats().dropped > 0 and source.stats().late == 0
        publisher.silenced.add(2)
        kill(2)
        wh.poll(lambda: wh.scene_node_props(page, "/swarm0/labels/label_2").get("text")
                == "d2 lost", page, 60, what="the lost drone's label in the client")
        colors = wh.scene_node_props(page, "/swarm0/drones")["batched_colors"]
        assert tuple(colors[6:9]) == DEAD_COLOR
        assert "lost d2" in view.txt_drones.value
        assert view.step_errors == 0
    finally:
        publisher.stop()
        page.close()
        view.close()



@pytest.mark.slow
def test_swarm_launch_web_end_to_end(browser: Any, tmp_path: Path) -> None:
    """The real thing: ``swarm launch --web`` (three drone processes over Zenoh, paced to
    real time), its printed URL opened in Chromium. Writes docs/live-view.png when it is
    missing or SWARM_UPDATE_SCREENSHOT=1."""
    import re
    import signal
    import subprocess
    import sys

    scenario_mod = pytest.importorskip("swarm.scenario")
    from dataclasses import replace

    s = scenario_mod.load_scenario(REPO / "scenarios" / "triangle_wind.toml")
    path = tmp_path / "tw.toml"
    path.write_text(scenario_mod.scenario_to_toml(replace(s, duration_s=45.0)))
    proc = subprocess.Popen([sys.executable, "-m", "swarm.cli", "launch", str(path), "--web",
                             "--port", "0", "--out", str(tmp_path / "run"), "--no-plots"],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    page = browser.new_page(viewport={"width": 1280, "height": 800})
    try:
        url = None
        for line in proc.stdout:
            m = re.search(r"live view of run \S+: (http://127\.0\.0\.1:\d+/?)", line)
            if m:
                url = m.group(1)
                break
        assert url, "swarm launch --web printed no URL"
        _check_page(page, url, 3)
        if os.environ.get("SWARM_UPDATE_SCREENSHOT") == "1" or not SCREENSHOT.exists():
            page.wait_for_timeout(4000)
            wh.save_screenshot(page, SCREENSHOT)
    finally:
        page.close()
        proc.send_signal(signal.SIGINT)
        try:
            proc.communicate(timeout=60)
        finally:
            if proc.poll() is None:
                proc.kill()


@pytest.mark.slow
def test_the_environments_human_mode_in_browser(browser: Any) -> None:
    """formation_v0's ``render_mode="human"`` is this live view: a policy stepping it in
    another thread shows three drones, moving, with the formation error charted."""
    import threading

    from swarm.env import formation_v0

    env = formation_v0.parallel_env(render_mode="human")
    env.reset(seed=5)
    stop = threading.Event()
    errors: list[BaseException] = []

    def fly() -> None:
        try:
            while not stop.is_set():
                if not env.agents:
                    env.reset()
                env.step({a: env.action_space(a).sample() * 0.2 for a in env.agents})
        except BaseException as exc:  # (reported by the test's thread)
            errors.append(exc)

    page = browser.new_page(viewport={"width": 1280, "height": 800})
    runner = threading.Thread(target=fly, daemon=True)
    runner.start()
    try:
        url = wh.poll(lambda: env.view_url, page, 60, what="the environment's view")
        _check_page(page, url, 3)
        assert env._viewer.view.step_errors == 0 and not errors
    finally:
        stop.set()
        runner.join(timeout=30)
        page.close()
        env.close()


# The page's viser client talks through a web worker that owns the websocket: keep it,
# and hand it a message of our own (what a page that ignores its disabled buttons sends).
CAPTURE_WORKER = """
const Real = window.Worker;
window.__workers = [];
window.Worker = function (...args) {
  const w = new Real(...args);
  window.__workers.push(w);
  return w;
};
window.Worker.prototype = Real.prototype;
"""
# Resolves once the page has drawn two more frames.
TWO_FRAMES = "() => new Promise(r => requestAnimationFrame(() => requestAnimationFrame(r)))"
FORGE_CLICK = """(uuid) => {
  for (const w of window.__workers) {
    w.postMessage({type: "send",
                   message: {type: "GuiUpdateMessage", uuid: uuid, updates: {value: true}}});
  }
  return window.__workers.length;
}"""


@pytest.mark.slow
def test_the_cockpit_in_browser_pauses_reshapes_loses_and_throws_a_gust(
        browser: Any, tmp_path: Path) -> None:
    """A lock-step launch with the cockpit and a control token (``swarm launch --web
    --lockstep --paused --web-control token``), driven by mouse clicks in Chromium.

    The page with the token: paused, every drone holds one tick; the leader's target,
    dragged, takes the leader there with the followers on their slots; a picked shape (a
    line) is flown; a click on the leader opens its panel, "Lose this drone" loses it and
    the handover shows; "Gust here" and a click in the scene throw a gust that the
    drones' wind arrows show. A second page without the token sees its controls
    disabled, and a click on its Pause button that it forges over its websocket anyway is
    refused and counted. The session, replayed by the in-process engine, equals the live
    run to 1e-9 m."""
    import threading
    from dataclasses import replace

    from swarm import actions, setpoints
    from swarm.engine.sim import simulate
    from swarm.link.launch import LaunchOptions, launch
    from swarm.model.wind import WindConfig
    from swarm.scenario import load_scenario, scenario_to_toml
    from web.app import live_on_bus

    # (calm air: the drones' wind arrows show the gust alone; 60 s, since under load the
    # steps below took some 35 s of it at 1x: the rest is flown unpaced)
    s = replace(load_scenario(REPO / "scenarios" / "triangle_wind.toml"), duration_s=60.0,
                wind=WindConfig())
    path = tmp_path / "tw.toml"
    path.write_text(scenario_to_toml(s))
    urls: list[str] = []
    on_bus = live_on_bus("127.0.0.1", 0, announce=urls.append, control_token="let-me-fly")
    done: dict[str, Any] = {}

    def fly() -> None:
        try:
            done["out"] = launch(LaunchOptions(scenario=path, out=tmp_path / "run",
                                               cockpit=True, speed=1.0, paused=True,
                                               on_bus=on_bus, plots=False))
        except BaseException as exc:  # (reported by the test's thread)
            done["error"] = exc

    flight = threading.Thread(target=fly, daemon=True)
    flight.start()
    pilot = browser.new_page(viewport={"width": 1280, "height": 800})
    watcher = browser.new_page(viewport={"width": 1280, "height": 800})
    watcher.add_init_script(CAPTURE_WORKER)
    try:
        wh.poll(lambda: urls and on_bus.cockpits, pilot, 120, what="the cockpit's view")
        cockpit = on_bus.cockpits[0]
        control = cockpit.control
        url = urls[0].split(": ", 1)[1]
        wh.open_view(pilot, url)
        wh.open_view(watcher, url)
        # the pilot unlocks its controls and pauses the run
        wh.gui_input(pilot, "Control token").fill("let-me-fly")
        pilot.get_by_role("button", name="Unlock controls").click()
        wh.poll(lambda: not pilot.get_by_role("button", name="Resume").is_disabled(), pilot,
                30, what="the pilot's controls to unlock")
        # (it starts paused: the pages loaded while the drones waited at the first tick)
        assert control.paused and pilot.get_by_role("button", name="Resume").count() == 1
        pilot.get_by_role("button", name="Resume").click()
        wh.poll(lambda: control.status()["t"] > 0.5, pilot, 60, what="the drones to fly")
        pilot.get_by_role("button", name="Pause").click()
        wh.poll(lambda: control.paused and len(set(control.ticks().values())) == 1
                and control.status()["state"] == "paused", pilot, 30,
                what="every drone held at one tick")
        wh.poll(lambda: pilot.get_by_role("button", name="Resume").count() == 1, pilot, 30,
                what="the button to say Resume")
        # the watcher: disabled controls, a wrong token, and a forged click refused
        wh.poll(lambda: watcher.get_by_role("button", name="Resume").count() == 1, watcher,
                30, what="the watcher's cockpit")
        assert watcher.get_by_role("button", name="Resume").is_disabled()
        assert watcher.get_by_role("button", name="Lose this drone").is_disabled()
        wh.gui_input(watcher, "Control token").fill("a guess")
        watcher.get_by_role("button", name="Unlock controls").click()
        wh.poll(lambda: cockpit.refused == 1, watcher, 30, what="the wrong token refused")
        assert watcher.evaluate(FORGE_CLICK, _pause_uuid(cockpit)) >= 1
        wh.poll(lambda: cockpit.refused == 2, watcher, 30, what="the forged click refused")
        assert control.paused  # (it would have resumed the run)
        # paused, the pilot drags the leader's target 1.5 m along x; then resumes
        target = on_bus.targets[0].handle
        start = np.array(target.position)
        client = on_bus.views[0].server.get_clients()[min(cockpit._clients)]  # (the pilot)
        _drag_along_x(pilot, client, target, 1.5)
        assert np.array(target.position)[0] - start[0] > 1.0
        box = pilot.locator('canvas[data-engine^="three.js"]').bounding_box()
        goal = np.array(target.position)
        pilot.get_by_role("button", name="Resume").click()
        wh.poll(lambda: not control.paused, pilot, 30, what="the run to resume")
        view = on_bus.views[0]

        def apart(i: int, j: int) -> float:  # as the view shows them
            p = view.source.frame().positions
            return float(np.linalg.norm(p[i] - p[j]))

        def at_goal() -> bool:  # the leader there, the followers on their slots
            lead = view.source.frame().positions[0]
            return bool(np.linalg.norm(lead - goal) < 0.25 and abs(apart(0, 1) - 1.5) < 0.2
                        and abs(apart(0, 2) - 1.5) < 0.2)

        wh.poll(at_goal, pilot, 30, what="the leader at the dragged target, in formation")
        # then picks a shape, loses a drone, throws a gust
        pilot.get_by_role("combobox", name="Shape").click()
        pilot.get_by_role("option", name="line", exact=True).click()
        pilot.get_by_role("button", name="Change shape").click()
        wh.poll(lambda: [a.kind for a in control.actions] == ["shape"], pilot, 30,
                what="the shape to be taken")
        # a line abreast from an equilateral triangle: the wingmen go from 1.5 m apart to 3
        assert apart(1, 2) == pytest.approx(1.5, abs=0.2)
        wh.poll(lambda: abs(apart(1, 2) - 3.0) < 0.15 and abs(apart(0, 1) - 1.5) < 0.15,
                pilot, 30, what="the drones to fly the line")
        # paused, a click on the leader in the scene opens its panel; it is lost, and the
        # handover shows
        pilot.get_by_role("button", name="Pause").click()
        wh.poll(lambda: control.status()["state"] == "paused", pilot, 30, what="a pause")
        c = cockpit._clients[min(cockpit._clients)]

        def click_leader() -> bool:
            lead = view.source.frame().positions[0]
            pilot.mouse.click(*_on_screen(box, client.camera, lead))
            return c.drone.value == "0"

        wh.poll(click_leader, pilot, 30, interval_ms=1000, what="a click on the leader")
        wh.poll(lambda: "**d0** (the scenario's leader), alive" in c.detail.content, pilot, 30,
                what="the leader's panel")
        # with the drone's own account of its link: what it sent, and took of its listeners
        wh.poll(lambda: re.search(r"it sent [1-9]\d* states .*it took: d1 [1-9]",
                                  c.detail.content, re.S), pilot, 30,
                what="the leader's own link report in its panel")
        pilot.get_by_role("button", name="Lose this drone").click()
        pilot.get_by_role("button", name="Resume").click()
        wh.poll(lambda: [a.kind for a in control.actions] == ["shape", "lose"], pilot, 30,
                what="the loss to be taken")
        # the successor (the scenario's: drone 1) leads, and the scene says so
        wh.poll(lambda: wh.scene_node_props(pilot, "/swarm0/labels/label_1").get("text")
                == "d1 leader" and wh.scene_node_props(pilot, "/swarm0/labels/label_0").get("text")
                == "d0 lost", pilot, 30, what="the handover in the page")
        assert any(e.kind == "leader_change" and e.drone_id == 1
                   for e in view.source.events())

        def longest_arrow() -> float:  # the wind arrows at the drones, in the browser
            pts = np.array(wh.scene_node_props(pilot, "/swarm0/wind_at_drones").get(
                "points", [])).reshape(-1, 2, 3)
            return float(np.linalg.norm(pts[:, 1] - pts[:, 0], axis=1).max(initial=0.0))

        assert longest_arrow() == 0.0  # (calm air)
        pilot.get_by_role("button", name="Gust here (then click the scene)").click()
        box = pilot.locator('canvas[data-engine^="three.js"]').bounding_box()
        # (below the middle of the view: the camera looks down at the formation's plane)
        wh.poll(lambda: (pilot.mouse.click(box["x"] + box["width"] / 2,
                                           box["y"] + box["height"] * 0.7) or True)
                and [a.kind for a in control.actions] == ["shape", "lose", "gust"], pilot,
                20, interval_ms=1000, what="a click in the scene to throw the gust")
        # aimed at the drones, its front reaches them: their arrows show it
        wh.poll(lambda: longest_arrow() > 0.1, pilot, 30, what="the gust at the drones")
        assert cockpit.refused == 2
        control.set_speed(None)  # (the rest of the flight as fast as it goes)
        flight.join(timeout=120)
    finally:
        pilot.close()
        watcher.close()
    assert not flight.is_alive() and "error" not in done, done
    out = done["out"]
    taken = actions.read(out / "events.jsonl", s)
    assert [a.kind for a in taken] == ["shape", "lose", "gust"] and taken[1].drone_id == 0
    steered = setpoints.read(out / "steering.jsonl")
    assert steered and np.allclose(steered[-1].value, goal)
    ref = simulate(actions.amend(s, taken), steering=steered)
    run = np.load(out / "trajectory.npz")["state"]
    assert np.nanmax(np.abs(run[..., 0:3] - ref.logs.state[..., 0:3])) <= 1e-9
    assert np.array_equal(np.isnan(run), np.isnan(ref.logs.state))


def _drag_along_x(page: Any, client: Any, target: Any, metres: float, tries: int = 3) -> None:
    """Drag the gizmo ``target`` by its x arrow ``metres`` on, as a person does: once the
    camera is still, hover the arrow, press, move, release. Under load the browser may
    draw no frame between the hover and the press and miss the arrow: then it grabs
    again from where the gizmo is (as a person would), up to ``tries`` times."""
    start = np.array(target.position)[0]
    seen: list[Any] = [None]

    def camera_still() -> bool:  # (the same as the browser reported half a second ago)
        now = (tuple(client.camera.position), tuple(client.camera.look_at))
        still, seen[0] = now == seen[0], now
        return still

    for _ in range(tries):
        wh.poll(camera_still, page, 30, what="the camera to settle")
        here = np.array(target.position)
        left = start + metres - here[0]
        box = page.locator('canvas[data-engine^="three.js"]').bounding_box()
        grab, to = (_on_screen(box, client.camera, here + np.array([dx, 0.0, 0.0]))
                    for dx in (0.4, 0.4 + left))  # (on the gizmo's x arrow, then on)
        page.mouse.move(*grab)
        page.evaluate(TWO_FRAMES)  # (the hover drawn: the press then finds the arrow)
        page.mouse.down()
        page.mouse.move(*to, steps=15)
        page.mouse.up()
        try:
            wh.poll(lambda: np.array(target.position)[0] - start > 0.7 * metres, page, 5,
                    what="the gizmo to be dragged along x")
            return
        except AssertionError:
            continue
    raise AssertionError(f"the gizmo did not follow {tries} drags along x")


def _on_screen(box: dict[str, float], camera: Any, point: np.ndarray) -> tuple[float, float]:
    """Where ``point`` (3,) [m] is drawn in the canvas ``box``, by the browser's camera
    (a pinhole: its position, look-at, up, vertical fov and aspect)."""
    pos, look, up = (np.asarray(v, dtype=float) for v in
                     (camera.position, camera.look_at, camera.up_direction))
    back = (pos - look) / np.linalg.norm(pos - look)
    right = np.cross(up, back)
    right /= np.linalg.norm(right)
    d = np.asarray(point, dtype=float) - pos
    x, y, z = d @ right, d @ np.cross(back, right), d @ back
    t = np.tan(camera.fov / 2)
    nx, ny = x / -z / (t * camera.aspect), y / -z / t
    return box["x"] + (nx + 1) / 2 * box["width"], box["y"] + (1 - ny) / 2 * box["height"]


def _pause_uuid(cockpit: Any) -> str:
    """The uuid of the Pause button of the browser that connected last (the server's
    handle: what its websocket messages name)."""
    return cockpit._clients[max(cockpit._clients)].pause._impl.uuid
