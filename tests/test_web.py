"""Tests of the web view (web/): sources and view logic without a browser, then the
served page in headless Chromium (``@pytest.mark.slow``).

The browser tests use ``swarm.transport.InProcessHub`` for the live feed when that
module is importable, else the minimal :class:`web_helpers.FakeBus`. Set
``SWARM_UPDATE_SCREENSHOT=1`` to rewrite ``docs/live-view.png`` (it is also written
when missing).
"""

from __future__ import annotations

import json
import math
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import viser
import web_helpers as wh

from web.app import (
    DEAD_COLOR,
    EDGE_DEAD_COLOR,
    PlaybackClock,
    SwarmView,
    assign_array,
    drone_color,
    wind_grid,
)
from web.sources import (
    FLAG_CRASHED,
    FLAG_LEADER,
    FLAG_RESEND,
    CompareSource,
    LiveSource,
    ReplaySource,
    RunFormatError,
    default_edges,
    formation_errors,
    is_compare_dir,
    load_source,
    quat_wxyz_from_euler,
    swarm_rms,
)

REPO = Path(__file__).resolve().parents[1]
SCREENSHOT = REPO / "docs" / "live-view.png"


# ---------------------------------------------------------------------------------------
# fixtures


@pytest.fixture
def run_dir(tmp_path: Path) -> Path:
    return wh.write_run_dir(tmp_path / "run", lose=(2, 12.0))


@pytest.fixture
def server() -> Any:
    srv = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield srv
    srv.stop()


def _rot(theta: float, phi: float, psi: float) -> np.ndarray:
    cx, sx, cy, sy, cz, sz = (math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta),
                              math.cos(psi), math.sin(psi))
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rz @ ry @ rx


def _quat_to_matrix(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


# ---------------------------------------------------------------------------------------
# pure helpers


def test_quaternion_is_zyx_euler() -> None:
    rng = np.random.default_rng(0)
    angles = rng.uniform(-math.pi, math.pi, size=(50, 3))
    q = quat_wxyz_from_euler(angles[:, 0], angles[:, 1], angles[:, 2])
    assert q.shape == (50, 4)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    for (theta, phi, psi), qi in zip(angles, q, strict=True):
        np.testing.assert_allclose(_quat_to_matrix(qi), _rot(theta, phi, psi), atol=1e-12)


def test_formation_error_and_rms_closed_form() -> None:
    pos = np.array([[3.0, 0, 0], [0, 4.0, 0], [1.0, 1.0, 1.0]])
    ref = np.array([[0.0, 0, 0], [0, 0, 0], [1.0, 1.0, 1.0]])
    e = formation_errors(pos, ref)
    np.testing.assert_allclose(e, [3.0, 4.0, 0.0])
    assert swarm_rms(e) == pytest.approx(math.sqrt(25 / 3))
    # a dead drone is left out; if none is alive, all count
    assert swarm_rms(e, np.array([True, False, True])) == pytest.approx(math.sqrt(9 / 2))
    assert swarm_rms(e, np.zeros(3, bool)) == pytest.approx(math.sqrt(25 / 3))
    batch = swarm_rms(np.stack([e, 2 * e]), np.ones((2, 3), bool))
    np.testing.assert_allclose(batch, [math.sqrt(25 / 3), 2 * math.sqrt(25 / 3)])


def test_default_edges_complete_then_chain() -> None:
    assert default_edges([0, 1, 2]) == [(0, 1), (0, 2), (1, 2)]
    assert len(default_edges(range(4))) == 6
    pos = np.array([[0.0, 0, 0], [4, 0, 0], [1, 0, 0], [3, 0, 0], [2, 0, 0]])
    assert default_edges([10, 11, 12, 13, 14], pos) == [(10, 12), (12, 14), (14, 13), (13, 11)]


def test_wind_grid_interpolates_the_drones_winds() -> None:
    pos = np.array([[0.0, 0, 2], [4, 0, 2], [0, 4, 2]])
    wind = np.array([[1.0, 0, 0], [0, 2, 0], [0, 0, 3]])
    np.testing.assert_allclose(wind_grid(pos, wind, pos), wind, atol=1e-6)
    same = wind_grid(pos, np.tile([2.0, -1.0, 0.0], (3, 1)), np.random.default_rng(1).
                     uniform(-5, 5, (20, 3)))
    np.testing.assert_allclose(same, np.tile([2.0, -1.0, 0.0], (20, 1)))


def test_drone_color_greys_out_the_dead() -> None:
    assert drone_color((1, 2, 3), True) == (1, 2, 3)
    assert drone_color((1, 2, 3), False) == DEAD_COLOR


def test_assign_array_keeps_the_state_and_falls_back_on_a_new_shape(server: Any) -> None:
    h = server.scene.add_line_segments("/assign", np.zeros((2, 2, 3)), (1, 2, 3))
    new = np.ones((2, 2, 3), dtype=np.float32)
    assign_array(h, "points", new)
    assert np.array_equal(h.points, new) and h.points is not new  # the server's own copy
    new[:] = 5.0  # (the caller promised not to; the stored state must not follow)
    assert np.array_equal(h.points, np.ones((2, 2, 3)))
    wider = np.full((3, 2, 3), 2.0, dtype=np.float32)
    assign_array(h, "points", wider)  # another shape: through viser's own setter
    assert h.points.shape == (3, 2, 3) and np.all(h.points == 2.0)


def test_flag_bits_match_the_wire_format() -> None:
    messages = pytest.importorskip("swarm.messages")
    assert FLAG_LEADER == messages.Flags.LEADER
    assert FLAG_CRASHED == messages.Flags.CRASHED
    assert FLAG_RESEND == messages.Flags.RESEND


# ---------------------------------------------------------------------------------------
# replay


def test_replay_frame_at_samples_and_between(run_dir: Path) -> None:
    src = ReplaySource(run_dir)
    with np.load(run_dir / "trajectory.npz") as npz:
        t, state, ref = npz["t"], npz["state"], npz["reference"]
        rotor, wind = npz["rotor_speed"], npz["wind"]
    assert src.duration == pytest.approx(20.0)
    assert src.controller == "consensus_ladrc"
    k = 137
    f = src.frame_at(float(t[k]))
    assert f.state.shape == (3, 12) and f.reference.shape == (3, 3)
    assert f.rotor_speed.shape == (3, 4) and f.wind.shape == (3, 3) and f.alive.dtype == bool
    np.testing.assert_array_equal(f.drone_ids, [0, 1, 2])
    np.testing.assert_allclose(f.state, state[k])
    np.testing.assert_allclose(f.reference, ref[k])
    np.testing.assert_allclose(f.rotor_speed, rotor[k])
    np.testing.assert_allclose(f.wind, wind[k])
    np.testing.assert_allclose(f.errors, np.linalg.norm(state[k, :, :3] - ref[k], axis=1))
    mid = src.frame(float(t[k] + t[k + 1]) / 2)
    np.testing.assert_allclose(mid.positions, (state[k, :, :3] + state[k + 1, :, :3]) / 2)
    np.testing.assert_allclose(mid.reference, (ref[k] + ref[k + 1]) / 2)
    assert src.frame(-5.0).t == 0.0 and src.frame(99.0).t == pytest.approx(20.0)
    assert f.leader == 0
    np.testing.assert_array_equal(f.follower_mask, [False, True, True])


def test_replay_yaw_interpolates_the_short_way(tmp_path: Path) -> None:
    d = wh.write_run_dir(tmp_path / "r", duration=1.0)
    with np.load(d / "trajectory.npz") as npz:
        arrays = dict(npz)
    arrays["state"][0, :, 8] = math.pi - 0.1
    arrays["state"][1, :, 8] = -math.pi + 0.1
    np.savez(d / "trajectory.npz", **arrays)
    f = ReplaySource(d).frame(float(arrays["t"][0] + arrays["t"][1]) / 2)
    np.testing.assert_allclose(np.abs(f.state[:, 8]), math.pi, atol=1e-9)


def test_replay_history_window_and_errors(run_dir: Path) -> None:
    src = ReplaySource(run_dir)
    h = src.history(10.0, 4.0, max_points=50)
    assert len(h.t) <= 50 and h.t[-1] == pytest.approx(10.0) and h.t[0] >= 6.0 - 1e-9
    assert h.errors.shape == (len(h.t), 3) and h.positions.shape == (len(h.t), 3, 3)
    np.testing.assert_allclose(h.rms, swarm_rms(h.errors))  # all alive before 12 s
    after = src.history(15.0, 1.0)
    np.testing.assert_allclose(after.rms, np.sqrt((after.errors[:, :2] ** 2).mean(axis=1)))
    assert src.path(0, 5.0).shape[1] == 3
    assert len(src.history(-1.0, 0.5).t) == 0


def test_replay_death_from_events_without_alive_array(tmp_path: Path) -> None:
    d = wh.write_run_dir(tmp_path / "r", lose=(1, 8.0), with_alive=False)
    src = ReplaySource(d)
    np.testing.assert_array_equal(src.frame(7.9).alive, [True, True, True])
    np.testing.assert_array_equal(src.frame(8.0).alive, [True, False, True])
    assert [e.kind for e in src.events(8.0)] == ["start", "drone_lost"]
    assert src.events(8.0)[-1].describe() == "t=8.00 s drone_lost d1: liveliness lost"


def test_replay_manifest_edges_and_leader_change(tmp_path: Path) -> None:
    d = wh.write_run_dir(tmp_path / "r", edges=[[1, 0], [1, 2], [2, 1]])  # directed pairs
    with (d / "events.jsonl").open("a") as fh:
        fh.write(json.dumps({"t": 5.0, "kind": "leader_change", "drone_id": 1}) + "\n")
        fh.write("not json\n")
        fh.write(json.dumps({"t": None, "wall": 1.7e9 + 7.5, "kind": "hold"}) + "\n")
    src = ReplaySource(d)
    assert src.edges == [(0, 1), (1, 2)]
    assert src.frame(4.9).leader == 0 and src.frame(5.0).leader == 1
    hold = next(e for e in src.events() if e.kind == "hold")
    assert hold.t == pytest.approx(7.5)  # from its wall time, relative to "start"


@pytest.mark.parametrize(("key", "bad", "match"), [
    ("state", np.zeros((5, 3, 11)), r"trajectory\.npz: state: expected shape \(5, \?, 12\)"),
    ("reference", None, r"trajectory\.npz: missing array 'reference'"),
])
def test_replay_rejects_malformed_runs(tmp_path: Path, key: str, bad: Any, match: str) -> None:
    arrays = {"t": np.arange(5.0), "state": np.zeros((5, 3, 12)), "drone_ids": np.arange(3),
              "reference": np.zeros((5, 3, 3))}
    if bad is None:
        del arrays[key]
    else:
        arrays[key] = bad
    (tmp_path / "r").mkdir()
    np.savez(tmp_path / "r" / "trajectory.npz", **arrays)
    with pytest.raises(RunFormatError, match=match):
        ReplaySource(tmp_path / "r")
    with pytest.raises(RunFormatError, match=r"no trajectory\.npz"):
        ReplaySource(tmp_path)


def test_playback_clock() -> None:
    now = [100.0]
    clock = PlaybackClock(0.0, 10.0, wall=lambda: now[0])
    now[0] += 2.0
    assert clock.t == pytest.approx(2.0)
    clock.set_speed(4.0)
    now[0] += 1.0
    assert clock.t == pytest.approx(6.0)
    clock.pause()
    now[0] += 5.0
    assert clock.t == pytest.approx(6.0) and not clock.playing
    clock.seek(9.0)
    clock.play()
    now[0] += 0.5  # 9 + 2 = 11 -> loops to 1
    assert clock.t == pytest.approx(1.0)
    clock.loop = False
    now[0] += 10.0
    assert clock.t == pytest.approx(10.0) and not clock.playing
    with pytest.raises(ValueError, match="speed"):
        clock.set_speed(0.0)


# ---------------------------------------------------------------------------------------
# the view, without a browser


def test_view_ghosts_edges_and_dead_drone(run_dir: Path, server: Any) -> None:
    view = SwarmView(server, ReplaySource(run_dir), playing=False)
    layer = view.layers[0]
    assert layer.ids == (0, 1, 2)
    view.clock.seek(5.0)
    view.step()
    f = ReplaySource(run_dir).frame(5.0)
    # instances: the three drones, then their ghosts at the references
    np.testing.assert_allclose(layer.drones.batched_positions[:3], f.positions, atol=1e-5)
    np.testing.assert_allclose(layer.drones.batched_wxyzs[:3], f.quaternions, atol=1e-6)
    np.testing.assert_allclose(layer.drones.batched_positions[4:], f.reference[1:], atol=1e-5)
    np.testing.assert_array_equal(layer.drones.batched_scales, [1, 1, 1, 0, 1, 1])  # no leader's
    np.testing.assert_allclose(layer.drones.batched_opacities, [1, 1, 1, 0.3, 0.3, 0.3])
    # formation edges (0, 1), (0, 2), (1, 2), then each drone's line to its reference
    np.testing.assert_allclose(layer.lines.points[1], [f.positions[0], f.positions[2]],
                               atol=1e-5)
    np.testing.assert_allclose(layer.lines.points[3 + 2], [f.positions[2], f.reference[2]],
                               atol=1e-5)
    assert tuple(layer.drones.batched_colors[2]) == layer.color_of(2)
    assert layer.labels[0].text == "d0 leader"
    np.testing.assert_allclose(layer.labels[1].position[:2], f.positions[1, :2], atol=1e-6)
    assert view.txt_drones.value == "3/3 alive, leader d0"
    assert view.plot_err.data[0][-1] == pytest.approx(5.0)
    assert [x["label"] for x in view.plot_err.series] == ["t [s]", "d0", "d1", "d2", "swarm RMS"]
    hist = ReplaySource(run_dir).history(5.0, 20.0, 200)
    np.testing.assert_allclose(view.plot_err.data[1], hist.errors[:, 0])
    np.testing.assert_allclose(view.plot_err.data[4], hist.rms)

    view.clock.seek(13.0)
    view.step()
    view._tick = 0
    view.step()  # the same time: nothing resent, nothing breaks
    assert layer.labels[2].text == "d2 lost"
    assert tuple(layer.drones.batched_colors[2]) == DEAD_COLOR
    assert tuple(layer.drones.batched_colors[3 + 2]) == DEAD_COLOR  # its ghost
    assert tuple(layer.drones.batched_colors[1]) == layer.color_of(1)
    assert tuple(layer.lines.colors[1, 0]) == EDGE_DEAD_COLOR  # edge (0, 2)
    assert tuple(layer.lines.colors[0, 0]) != EDGE_DEAD_COLOR  # edge (0, 1)
    assert "lost d2" in view.txt_drones.value
    assert view.txt_event.value.startswith("t=12.00 s drone_lost d2")
    view.clock.seek(3.0)
    view._tick = 0
    view.step()
    assert layer.labels[2].text == "d2" and tuple(layer.drones.batched_colors[2]) != DEAD_COLOR


def test_view_rotor_choice_rebuilds_chart(run_dir: Path, server: Any) -> None:
    view = SwarmView(server, ReplaySource(run_dir), playing=False)
    view.clock.seek(4.0)
    every = round(view.cfg.pose_hz / view.cfg.chart_hz)
    for _ in range(2 * every):  # the rotor chart is sent every other chart update
        view.step()
    assert len(view.plot_rotor.data) == 3  # t, min, max
    assert view.plot_rotor.data[0][-1] == pytest.approx(4.0)
    view.dd_rotor.value = "d1"
    for _ in range(2 * every):
        view.step()
    assert len(view.plot_rotor.data) == 5  # t, four rotors
    f = ReplaySource(run_dir).frame(4.0)
    np.testing.assert_allclose([r[-1] for r in view.plot_rotor.data[1:]], f.rotor_speed[1])
    np.testing.assert_allclose(view.plot_alt.data[2][-1], f.positions[1, 2])


def test_compare_mode_loading(tmp_path: Path, server: Any) -> None:
    d = wh.write_compare_dir(tmp_path / "cmp")
    assert is_compare_dir(d) and not is_compare_dir(d / "consensus_ladrc")
    src = load_source(d)
    assert isinstance(src, CompareSource)
    assert [s.controller for s in src.sources] == ["consensus_ladrc", "decentralised_pd"]
    assert src.sources[1].rms.mean() > src.sources[0].rms.mean()
    assert src.duration == pytest.approx(20.0)
    view = SwarmView(server, src, playing=False)
    assert len(view.layers) == 2
    view.clock.seek(6.0)
    view.step()
    assert [s["label"] for s in view.plot_rms.series[1:]] == ["RMS LADRC", "RMS PD"]
    assert len(view.plot_rms.data) == 3 and len(view.plot_err.data) == 7
    np.testing.assert_allclose(view.layers[1].root_frame.position, 0.0)
    view.set_layout("side by side")
    assert view.layers[1].root_frame.position[1] > 5.0
    view.set_layout("overlaid")
    np.testing.assert_allclose(view.layers[1].root_frame.position, 0.0)
    with pytest.raises(ValueError, match="layout"):
        view.set_layout("stacked")
    with pytest.raises(RunFormatError, match="decentralised_pd"):
        shutil.rmtree(d / "decentralised_pd")
        CompareSource(d)


# ---------------------------------------------------------------------------------------
# live, without a browser


def _msg(drone: int, tick: int, t: float, flags: int = 0, i: int = 0) -> Any:
    s = wh.formation_at(t)
    return wh.FakeStateMessage("unit", drone, tick, t, s["state"][0, i], np.zeros(4),
                               s["reference"][0, i], s["rotor_speed"][0, i], flags)


def test_live_counts_late_duplicate_dropped_and_malformed() -> None:
    bus = wh.FakeBus()
    src = LiveSource(bus)
    assert src.frame() is None and len(src.drone_ids) == 0
    for tick in (0, 20, 40, 100, 60, 100):  # stride 20: 60 and 80 missing, 60 late, dup 100
        bus.publish_state(_msg(0, tick, tick / 1000, flags=FLAG_LEADER))
    bus.publish_state(_msg(1, 0, 0.0, flags=FLAG_RESEND, i=1))
    bus.publish_state(_msg(1, 0, 0.0, flags=FLAG_RESEND, i=1))
    bus.publish_state(wh.FakeStateMessage("unit", 2, 0, 0.0, np.zeros(11), np.zeros(4),
                                          np.zeros(3), np.zeros(4)))
    st = src.stats()
    assert (st.received, st.late, st.duplicate, st.dropped, st.malformed) == (5, 1, 2, 2, 1)
    assert st.bus == {"sent": 9}
    assert "dropped 2, late 1" in st.describe()
    f = src.frame()
    np.testing.assert_array_equal(f.drone_ids, [0, 1])
    assert f.t == pytest.approx(0.1) and f.leader == 0


def test_live_liveliness_and_crash_grey_out() -> None:
    bus = wh.FakeBus()
    src = LiveSource(bus, drone_ids=[0, 1, 2])
    bus.set_alive(2, False)  # lost before its first message
    for i in range(3):
        bus.publish_state(_msg(i, 1, 0.02, i=i, flags=FLAG_LEADER if i == 0 else 0))
    bus.publish_state(_msg(7, 1, 0.02))  # not one of ours
    np.testing.assert_array_equal(src.frame().alive, [True, True, False])
    bus.publish_state(_msg(1, 2, 0.04, flags=FLAG_CRASHED, i=1))
    np.testing.assert_array_equal(src.frame().alive, [True, False, False])
    kinds = [(e.kind, e.drone_id) for e in src.events()]
    assert kinds == [("drone_lost", 2), ("drone_lost", 1)]
    bus.set_alive(2, True)
    assert src.frame().alive[2] and src.events()[-1].kind == "drone_back"


def test_live_history_is_resampled_and_windowed() -> None:
    bus = wh.FakeBus()
    src = LiveSource(bus, history_s=5.0, history_dt=0.02)
    for k in range(400):  # 8 s at 50 Hz, drone 1 at half the rate
        t = k * 0.02
        sample = wh.formation_at(t)
        for i in range(3):
            if i != 1 or k % 2 == 0:
                bus.publish_state(wh.make_message("unit", i, k, t, sample, i, i == 0))
    h = src.history(None, window=3.0, max_points=61)
    assert h.t.shape == (61,) and h.t[-1] == pytest.approx(7.98) and h.t[0] == pytest.approx(4.98)
    truth = wh.formation_at(h.t)
    expect = formation_errors(truth["state"][:, :, :3], truth["reference"])
    np.testing.assert_allclose(h.errors, expect, atol=0.01)
    np.testing.assert_allclose(h.rms, swarm_rms(h.errors))
    assert len(src.path(0)) <= 400
    assert src.path(0)[0] == pytest.approx(wh.formation_at(8 - 5.0)["state"][0, 0, :3], abs=0.1)


def test_live_view_adds_drones_as_they_appear(server: Any) -> None:
    bus = wh.FakeBus()
    view = SwarmView(server, LiveSource(bus))
    view.step()  # nothing yet
    sample = wh.formation_at(0.0)
    bus.publish_state(wh.make_message("unit", 0, 0, 0.0, sample, 0, True))
    view.step()
    assert view.layers[0].ids == (0,)
    for i in (1, 2):
        bus.publish_state(wh.make_message("unit", i, 0, 0.0, sample, i, False))
    view._tick = 0
    view.step()
    assert view.layers[0].ids == (0, 1, 2)
    assert [s["label"] for s in view.plot_err.series[1:]] == ["d0", "d1", "d2", "swarm RMS"]
    assert view.layers[0].edge_pairs == [(0, 1), (0, 2), (1, 2)]


# ---------------------------------------------------------------------------------------
# in the browser


@pytest.fixture(scope="module")
def browser() -> Any:
    if not Path(wh.CHROMIUM).exists():
        pytest.skip(f"{wh.CHROMIUM} is absent: the browser tests need Debian's chromium")
    sync_api = pytest.importorskip("playwright.sync_api")
    with sync_api.sync_playwright() as pw:
        b = wh.launch_browser(pw)
        yield b
        b.close()


def _check_page(page: Any, url: str, n_drones: int) -> None:
    """The checks shared by the replay and live pages."""
    wh.open_view(page, url)
    wh.poll(lambda: wh.colored_fraction(wh.scene_pixels(page)) > 0.002, page, 90,
            what="coloured drone pixels in the three.js canvas")

    def error_chart() -> dict[str, Any] | None:
        charts = {c["title"]: c for c in wh.uplot_summary(page)}
        c = charts.get("Formation error [m]")
        labels = [f"d{i}" for i in range(n_drones)]
        if c and c["labels"][1:1 + n_drones] == labels and len(charts) >= 3 and all(
                n > 10 for n in c["finite"][1:]):
            return c
        return None

    chart = wh.poll(error_chart, page, 60, what="a formation-error series per drone, with data")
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


def _live_feed() -> tuple[Any, Any, Any]:
    """(viewer bus, publish(i, msg), kill(i)), over InProcessHub when it exists."""
    try:
        from swarm.transport import InProcessHub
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
        _check_page(page, view.url, 3)
        assert source.stats().dropped > 0 and source.stats().late == 0
        publisher.silenced.add(2)
        kill(2)
        wh.poll(lambda: wh.scene_node_props(page, "/swarm0/label_2").get("text")
                == "d2 lost", page, 60, what="the lost drone's label in the client")
        colors = wh.scene_node_props(page, "/swarm0/drones")["batched_colors"]
        assert tuple(colors[6:9]) == DEAD_COLOR
        assert "lost d2" in view.txt_drones.value
        assert view.step_errors == 0
    finally:
        publisher.stop()
        page.close()
        view.close()


def test_live_on_bus_takes_the_scenario() -> None:
    """``swarm launch --web`` hands its bus and scenario to ``live_on_bus``'s callback."""
    scenario_mod = pytest.importorskip("swarm.scenario")
    from web.app import live_on_bus, scenario_settings

    path = REPO / "scenarios" / "triangle_wind.toml"
    if not path.exists():
        pytest.skip(f"{path} is absent")
    scenario = scenario_mod.load_scenario(path)
    lines: list[str] = []
    callback = live_on_bus("127.0.0.1", 0, announce=lines.append)
    bus = wh.FakeBus("tw")
    view = callback(bus, scenario, "tw-1234")
    try:
        assert lines == [f"live view of run tw-1234: {view.url}"]
        src = view.layers[0].source
        assert isinstance(src, LiveSource)
        assert src.controller == f"consensus_{scenario.controller.kind}"
        assert src.frame_points.shape == (400 * len(scenario.drones), 3)
        assert src.name == scenario.name and src.has_wind
        for i in scenario.drone_ids:
            bus.publish_state(_msg(i, 1, 1.0, i=i % 3))
        f = src.frame()
        assert f.leader == scenario.formation.leader
        np.testing.assert_allclose(f.wind, src.wind_field.velocity(1.0, f.positions))
        assert src.edges == scenario_settings(scenario)["edges"]
        view.step()
        assert view.layers[0].wind_shown
    finally:
        view.close()
    assert scenario_settings(None) == {}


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
