"""Tests of the web view (web/): sources and view logic without a browser, then the
served page in headless Chromium (``@pytest.mark.slow``).

The browser tests use ``swarm.transport.InProcessHub`` for the live feed when that
module is importable, else the minimal :class:`web_helpers.FakeBus`. Set
``SWARM_UPDATE_SCREENSHOT=1`` to rewrite ``docs/live-view.png`` (it is also written
when missing). Two module fixtures run the simulator (``swarm run`` and
``swarm.compare.compare`` of :data:`web_helpers.SMALL_PATH_SCENARIO`); the first run
compiles numba kernels (20-40 s).
"""

from __future__ import annotations

import itertools
import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import viser
import web_helpers as wh

from swarm.messages import Flags
from swarm.metrics import error_norm
from web.clock import PlaybackClock
from web.geometry import (
    LABEL_HEIGHT,
    LABEL_LIFT,
    default_edges,
    label_layout,
    quat_wxyz_from_euler,
    wind_grid,
)
from web.live import LiveSource, formation_errors_at
from web.model import FORMATION, TRACKING, swarm_rms
from web.replay import CompareSource, ReplaySource, RunFormatError, is_compare_dir, load_source
from web.scene import DEAD_COLOR, EDGE_DEAD_COLOR, assign_array, drone_color
from web.view import SwarmView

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


def _small_scenario(tmp: Path, duration: float) -> Path:
    path = tmp / "small_path.toml"
    path.write_text(wh.SMALL_PATH_SCENARIO.format(duration=duration))
    return path


@pytest.fixture(scope="module")
def swarm_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A run directory written by ``swarm run`` of the small path-frame scenario."""
    tmp = tmp_path_factory.mktemp("swarm_run")
    out = tmp / "run"
    proc = subprocess.run([sys.executable, "-m", "swarm.cli", "run",
                           str(_small_scenario(tmp, 9.0)), "--out", str(out), "--no-plots"],
                          cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return out


@pytest.fixture(scope="module")
def swarm_compare(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A compare directory written by ``swarm.compare.compare`` (the 2 x 2 design)."""
    from swarm.compare import compare
    from swarm.scenario import load_scenario

    tmp = tmp_path_factory.mktemp("swarm_compare")
    compare(load_scenario(_small_scenario(tmp, 3.0)), tmp / "cmp", plots=False)
    return tmp / "cmp"


def _centroid(frame: Any) -> np.ndarray:
    return frame.alive_positions.mean(axis=0)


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


def test_tracking_error_and_rms_closed_form() -> None:
    pos = np.array([[3.0, 0, 0], [0, 4.0, 0], [1.0, 1.0, 1.0]])
    ref = np.array([[0.0, 0, 0], [0, 0, 0], [1.0, 1.0, 1.0]])
    e = error_norm(pos, ref)
    np.testing.assert_allclose(e, [3.0, 4.0, 0.0])
    assert swarm_rms(e) == pytest.approx(math.sqrt(25 / 3))
    # a dead drone is left out; if none is alive, all count
    assert swarm_rms(e, np.array([True, False, True])) == pytest.approx(math.sqrt(9 / 2))
    assert swarm_rms(e, np.zeros(3, bool)) == pytest.approx(math.sqrt(25 / 3))
    batch = swarm_rms(np.stack([e, 2 * e]), np.ones((2, 3), bool))
    np.testing.assert_allclose(batch, [math.sqrt(25 / 3), 2 * math.sqrt(25 / 3)])
    # NaN (a formation error that is undefined) never counts; all NaN gives NaN
    assert swarm_rms(np.array([3.0, np.nan, 4.0])) == pytest.approx(math.sqrt(25 / 2))
    assert np.isnan(swarm_rms(np.full(3, np.nan)))


def test_formation_errors_at_agrees_with_swarm_report() -> None:
    """The live view's formation error (leader given, drones in any order and subset)
    is swarm.report's, in the path frame, before and after a leader handover."""
    report = pytest.importorskip("swarm.report")
    scenario = wh.synthetic_scenario(duration=20.0)
    t = np.linspace(0.0, 10.0, 41)
    truth = wh.formation_at(t)
    pos = truth["state"][:, :, 0:3]
    alive = np.ones((len(t), 3), bool)
    alive[25:, 0] = False  # the leader is lost: its successor (the lowest id) leads
    expect = report.formation_errors(scenario, t, pos, alive)
    leader = np.where(np.arange(len(t)) < 25, 0, 1)
    got = formation_errors_at(scenario, t, pos[:, ::-1], [2, 1, 0], leader)[:, ::-1]
    ok = alive
    np.testing.assert_allclose(got[ok], expect[ok], atol=1e-12)
    np.testing.assert_allclose(got[:25, 0], 0.0, atol=1e-12)  # the leader, then its successor
    np.testing.assert_allclose(got[25:, 1], 0.0, atol=1e-12)
    assert got[:25, 1].max() > 0.05  # the followers lag their slots: not trivially zero
    only = formation_errors_at(scenario, t, pos[:, 1:], [1, 2], np.zeros(len(t), int))
    assert np.isnan(only).all()  # the leader never heard: unknown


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


def test_label_layout_scales_with_the_spacing() -> None:
    tri = np.array([[0.0, 0, 2], [1.5, 0, 2], [0, 2.0, 2]])
    h, lift = label_layout(tri, 1.6)
    assert h == pytest.approx(LABEL_HEIGHT * 1.5) and lift == pytest.approx(LABEL_LIFT * 1.5)
    # "d0 leader" beside "d1" (glyphs about 0.6 h wide), centred above drones 1.5 m apart
    assert 0.5 * 0.6 * h * (len("d0 leader") + len("d1")) < 1.5
    assert label_layout(np.vstack([tri, np.full((1, 3), np.nan)]), 1.6) == (h, lift)
    assert label_layout(tri * 0.1, 1.6)[0] == pytest.approx(0.04)  # floor: still legible
    assert label_layout(tri * 10, 1.6)[0] == pytest.approx(0.15 * 1.6)  # cap: the drawing
    assert label_layout(tri[:1], 1.6)[0] == pytest.approx(0.15 * 1.6)  # a lone drone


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
    np.testing.assert_allclose(f.tracking_errors,
                               np.linalg.norm(state[k, :, :3] - ref[k], axis=1))
    np.testing.assert_allclose(f.formation, src.formation[k])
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
    report = pytest.importorskip("swarm.report")
    src = ReplaySource(run_dir)
    assert src.formation_note is None  # the synthetic run has its scenario.toml
    h = src.history(10.0, 4.0, max_points=50)
    assert len(h.t) <= 50 and h.t[-1] == pytest.approx(10.0) and h.t[0] >= 6.0 - 1e-9
    assert h.tracking.shape == (len(h.t), 3) and h.positions.shape == (len(h.t), 3, 3)
    np.testing.assert_allclose(h.tracking_rms, swarm_rms(h.tracking))  # all alive before 12 s
    # formation error: swarm.report's; its RMS over the followers (the leader's is zero)
    k = np.searchsorted(src.t, h.t)
    scenario = wh.synthetic_scenario()
    np.testing.assert_allclose(h.formation, report.formation_errors(
        scenario, src.t, src.state[:, :, 0:3], src.alive)[k])
    np.testing.assert_allclose(h.formation[:, 0], 0.0)
    np.testing.assert_allclose(h.formation_rms, np.sqrt((h.formation[:, 1:] ** 2).mean(axis=1)))
    assert h.errors(FORMATION)[1] is h.formation_rms and h.errors(TRACKING)[0] is h.tracking
    after = src.history(15.0, 1.0)
    np.testing.assert_allclose(after.tracking_rms,
                               np.sqrt((after.tracking[:, :2] ** 2).mean(axis=1)))
    assert np.isnan(after.formation[:, 2]).all()  # d2 is lost
    np.testing.assert_allclose(after.formation_rms, after.formation[:, 1])
    assert src.path(0, 5.0).shape[1] == 3
    assert len(src.history(-1.0, 0.5).t) == 0


def test_replay_death_from_events_without_alive_array(tmp_path: Path) -> None:
    d = wh.write_run_dir(tmp_path / "r", lose=(1, 8.0), with_alive=False, scenario=False)
    src = ReplaySource(d)
    # without scenario.toml the formation error is unknown, and the source says why
    assert src.formation_note == "no scenario.toml in the run directory"
    assert src.frame(1.0).formation is None and np.isnan(src.history(5.0, 2.0).formation).all()
    np.testing.assert_array_equal(src.frame(7.9).alive, [True, True, True])
    np.testing.assert_array_equal(src.frame(8.0).alive, [True, False, True])
    assert [e.kind for e in src.events(8.0)] == ["start", "drone_lost"]
    assert src.events(8.0)[-1].describe() == "t=8.00 s drone_lost d1: liveliness lost"


def test_replay_manifest_edges_and_leader_change(tmp_path: Path) -> None:
    d = wh.write_run_dir(tmp_path / "r", edges=[[1, 0], [1, 2], [2, 1]])  # directed pairs
    with (d / "events.jsonl").open("a") as fh:
        fh.write(json.dumps({"t": 5.0, "kind": "leader_change", "drone_id": 1}) + "\n")
        fh.write(json.dumps(["not", "an", "event"]) + "\n")  # skipped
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
    (tmp_path / "r" / "manifest.json").write_text("{}")
    with pytest.raises(RunFormatError, match=match):
        ReplaySource(tmp_path / "r")
    with pytest.raises(RunFormatError, match=r"no trajectory\.npz"):
        ReplaySource(tmp_path)


def test_replay_names_the_file_that_is_malformed(run_dir: Path) -> None:
    """The run is read by swarm.rundir.read_run; what it cannot read is a RunFormatError
    that names the file (and the line) and says what is wrong."""
    from web import sources

    assert sources.RunFormatError is RunFormatError  # what swarm replay catches
    ReplaySource(run_dir)  # as written: fine
    events = run_dir / "events.jsonl"
    good = events.read_text()
    events.write_text(good + "not json\n")
    with pytest.raises(RunFormatError, match=r"events\.jsonl: line 4: not JSON"):
        ReplaySource(run_dir)
    events.write_text(good)
    (run_dir / "manifest.json").write_text("{")
    with pytest.raises(RunFormatError, match=r"manifest\.json: not JSON"):
        ReplaySource(run_dir)
    (run_dir / "manifest.json").write_text("[1, 2]")
    with pytest.raises(RunFormatError, match=r"manifest\.json: expected a JSON object"):
        ReplaySource(run_dir)
    (run_dir / "manifest.json").unlink()
    with pytest.raises(RunFormatError, match=r"no manifest\.json"):
        load_source(run_dir)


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
    # the scenario's graph, (0, 1) and (0, 2), then each drone's line to its reference
    assert layer.edge_pairs == [(0, 1), (0, 2)]
    np.testing.assert_allclose(layer.lines.points[1], [f.positions[0], f.positions[2]],
                               atol=1e-5)
    np.testing.assert_allclose(layer.lines.points[2 + 2], [f.positions[2], f.reference[2]],
                               atol=1e-5)
    assert tuple(layer.drones.batched_colors[2]) == layer.color_of(2)
    assert layer.labels[0].text == "d0 leader"
    np.testing.assert_allclose(layer.labels[1].position[:2], f.positions[1, :2], atol=1e-6)
    # labels sized and lifted by the nearest-neighbour distance, so neighbours' stay apart
    nn = min(np.linalg.norm(f.positions[i] - f.positions[j]) for i in range(3)
             for j in range(3) if i != j)
    assert layer.labels[1].font_size_mode == "scene"
    height = layer.labels[1].font_scene_height
    assert height == pytest.approx(min(LABEL_HEIGHT * nn, 0.15 * view.cfg.drone_size))
    assert layer.labels[1].position[2] - f.positions[1, 2] == pytest.approx(LABEL_LIFT * nn)
    assert view.txt_drones.value == "3/3 alive, leader d0"
    assert view.plot_err.data[0][-1] == pytest.approx(5.0)
    assert [x["label"] for x in view.plot_err.series] == ["t [s]", "d0", "d1", "d2", "swarm RMS"]
    assert view.plot_err.title == "Formation error [m]" and view.metric == FORMATION
    hist = ReplaySource(run_dir).history(5.0, 20.0, 200)
    np.testing.assert_allclose(view.plot_err.data[2], hist.formation[:, 1])
    np.testing.assert_allclose(view.plot_err.data[4], hist.formation_rms)
    view.set_metric(TRACKING)  # what the dropdown does
    view._tick = 0
    view.step()
    assert view.plot_err.title.startswith("Tracking error")
    assert view.dd_metric.value.startswith("tracking error")
    np.testing.assert_allclose(view.plot_err.data[2], hist.tracking[:, 1])
    np.testing.assert_allclose(view.plot_err.data[4], hist.tracking_rms)
    view.set_metric(FORMATION)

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


def test_view_camera_target_glides_to_the_centroid(run_dir: Path, server: Any) -> None:
    """Without a browser: the follow target snaps to the centroid after a seek and
    then lags it by a first-order filter at chart_hz; the ground grid follows in
    whole 5 m sections."""
    view = SwarmView(server, ReplaySource(run_dir), playing=False)
    src = view.layers[0].source
    assert view.cb_follow.value  # on by default
    np.testing.assert_allclose(view.camera_target, _centroid(src.frame(0.0)))
    view.clock.seek(10.0)  # half a lap: 8 m away, a jump
    view._tick = 0
    view.step()
    c10 = _centroid(src.frame(10.0))
    np.testing.assert_allclose(view.camera_target, c10)
    assert tuple(view.ground.position) == (round(c10[0] / 5) * 5, round(c10[1] / 5) * 5, 0.0)
    view.clock.seek(10.5)
    view._tick = 0
    view.step()
    c = _centroid(src.frame(10.5))
    gain = 1 - math.exp(-1 / (view.cfg.chart_hz * view.cfg.follow_tau_s))
    np.testing.assert_allclose(view.camera_target, c10 + gain * (c - c10))
    for _ in range(20):  # paused: it keeps gliding until it is there
        view._tick = 0
        view.step()
    np.testing.assert_allclose(view.camera_target, c, atol=1e-3)
    r = max(np.linalg.norm(p - c) for p in src.frame(10.5).positions)
    assert view.camera_radius == pytest.approx(r)
    assert view.view_distance(r) > r  # the swarm and a margin fit the view


def test_replay_of_a_swarm_run_charts_its_formation_error(swarm_run: Path,
                                                          server: Any) -> None:
    """The default chart of a ``swarm run`` replay is swarm.report's formation error (path
    frame), its RMS the one metrics.json reports; the other choice is |p - r|."""
    from dataclasses import replace

    report = pytest.importorskip("swarm.report")
    from swarm.scenario import load_scenario

    scenario = load_scenario(swarm_run / "scenario.toml")
    assert scenario.formation.frame == "path"
    with np.load(swarm_run / "trajectory.npz") as npz:
        t, state, ref, alive = npz["t"], npz["state"], npz["reference"], npz["alive"]
    pos = state[:, :, 0:3]
    expect = report.formation_errors(scenario, t, pos, alive)
    # the slots turn at the corner: a world-frame reading would be another measure
    world = replace(scenario, formation=replace(scenario.formation, frame="world"))
    assert np.nanmax(np.abs(report.formation_errors(world, t, pos, alive) - expect)) > 0.5

    src = load_source(swarm_run)
    assert isinstance(src, ReplaySource) and src.formation_note is None
    np.testing.assert_allclose(src.formation, expect, equal_nan=True)
    metrics = json.loads((swarm_run / "metrics.json").read_text())["swarm"]
    keep = t >= scenario.trajectory.start_s
    pooled = src.formation[keep][:, 1:]  # the followers'
    assert math.sqrt(np.nanmean(pooled**2)) == pytest.approx(metrics["rms_formation_error_m"])

    view = SwarmView(server, src, playing=False)
    view.clock.seek(float(t[-1]))
    view.step()
    assert view.plot_err.title == "Formation error [m]"
    ts = np.asarray(view.plot_err.data[0])
    k = np.searchsorted(t, ts)
    np.testing.assert_allclose(t[k], ts)  # the chart shows logged samples
    for i in range(3):
        np.testing.assert_allclose(view.plot_err.data[1 + i], expect[k, i], equal_nan=True)
    np.testing.assert_allclose(view.plot_err.data[4],
                               np.sqrt(np.mean(expect[k, 1:] ** 2, axis=1)))
    view.set_metric(TRACKING)
    view._tick = 0
    view.step()
    track = np.linalg.norm(pos - ref, axis=-1)
    for i in range(3):
        np.testing.assert_allclose(view.plot_err.data[1 + i], track[k, i])
    np.testing.assert_allclose(view.plot_err.data[4], np.sqrt(np.mean(track[k] ** 2, axis=1)))
    assert view.plot_err.title == "Tracking error ‖p − r‖ [m]"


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


RMS_LABELS = ["RMS cons LADRC", "RMS dec PD", "RMS dec LADRC", "RMS cons PD"]


def test_compare_mode_loading(tmp_path: Path, server: Any) -> None:
    d = wh.write_compare_dir(tmp_path / "cmp")
    assert is_compare_dir(d) and not is_compare_dir(d / "consensus_ladrc")
    src = load_source(d)
    assert isinstance(src, CompareSource)
    assert [s.controller for s in src.sources] == list(wh.COMPARE_NOISE)
    assert src.sources[1].formation_rms.mean() > src.sources[0].formation_rms.mean()
    assert src.duration == pytest.approx(20.0)
    view = SwarmView(server, src, playing=False)
    assert len(view.layers) == 4
    view.clock.seek(6.0)
    view.step()
    assert [s["label"] for s in view.plot_rms.series[1:]] == RMS_LABELS
    assert len(view.plot_rms.data) == 5 and len(view.plot_err.data) == 13
    hist = src.sources[3].history(6.0, 20.0, 200)
    np.testing.assert_allclose(view.plot_rms.data[4], np.interp(view.plot_rms.data[0], hist.t,
                                                                hist.formation_rms))
    # side by side (the default): a 2 x 2 grid, one formation's width plus a gap apart
    pos = np.array([layer.root_frame.position for layer in view.layers])
    pitch = pos[1, 0]
    assert pitch >= 2.4 + view.cfg.side_by_side_gap  # the triangle is 2.4 m wide
    np.testing.assert_allclose(pos, [[0, 0, 0], [pitch, 0, 0], [0, -pitch, 0],
                                     [pitch, -pitch, 0]])
    assert [layer.name_label.text for layer in view.layers] == [
        "consensus LADRC", "decentralised PD", "decentralised LADRC", "consensus PD"]
    view.set_layout("overlaid")
    np.testing.assert_allclose([layer.root_frame.position for layer in view.layers], 0.0)
    view._tick = 0
    view.step()
    names_z = [layer.name_label.position[2] for layer in view.layers]
    assert all(b > a for a, b in itertools.pairwise(names_z))  # stacked, not on one another
    assert [layer.labels[0].visible for layer in view.layers] == [True, False, False, False]
    with pytest.raises(ValueError, match="layout"):
        view.set_layout("stacked")
    shutil.rmtree(d / "decentralised_pd")  # the controllers that exist are shown
    assert [s.controller for s in CompareSource(d).sources] == [
        "consensus_ladrc", "decentralised_ladrc", "consensus_pd"]
    for name in wh.COMPARE_NOISE:
        shutil.rmtree(d / name, ignore_errors=True)
    with pytest.raises(RunFormatError, match="none of the run directories"):
        CompareSource(d)


def test_compare_of_swarm_compare_shows_all_four(swarm_compare: Path, server: Any) -> None:
    """``swarm.compare.compare`` writes one run per controller of the 2 x 2 design; the
    replay shows each, labelled, with one RMS curve per controller."""
    from swarm.compare import CONTROLLERS

    src = load_source(swarm_compare)
    assert isinstance(src, CompareSource)
    assert [s.controller for s in src.sources] == list(CONTROLLERS)
    view = SwarmView(server, src, playing=False)
    view.clock.seek(2.0)
    view.step()
    assert len(view.layers) == 4 and all(layer.ids == (0, 1, 2) for layer in view.layers)
    assert [s["label"] for s in view.plot_rms.series[1:]] == RMS_LABELS
    assert len({layer.root for layer in view.layers}) == 4
    assert len({tuple(layer.root_frame.position) for layer in view.layers}) == 4
    assert all(layer.name_label.text for layer in view.layers)
    assert len({layer.color_of(0) for layer in view.layers}) == 4
    assert view.plot_rms.title == "Swarm RMS formation error [m]"
    for k, s in enumerate(src.sources):  # each curve is its run's formation RMS
        h = s.history(2.0, 20.0, 200)
        np.testing.assert_allclose(view.plot_rms.data[1 + k],
                                   np.interp(view.plot_rms.data[0], h.t, h.formation_rms))


# ---------------------------------------------------------------------------------------
# facts the view takes from swarm: controller names, the formation graph, the slots

OFFSET_LEADER_SCENARIO = """\
# Four drones in a chain 0 <- 1 <- 2 <- 3, drone 3 also pinned to the leader; the leader
# has an offset of its own, and the offsets turn with the path.
name = "offset_leader"
duration_s = 4.0
seed = 1

[trajectory]
kind = "circle"
position_m = [0.0, 0.0, 3.0]
radius_m = 5.0
period_s = 20.0
start_s = 0.0
ramp_s = 0.0

[formation]
leader = 0
edges = [[1, 0], [2, 1], [3, 2]]
pinned = [3]
frame = "path"
{drones}"""


def _offset_leader_scenario() -> Any:
    from swarm.scenario import parse_scenario

    offsets = [(1.0, 0.5, 0.0), (-0.5, 1.5, 0.0), (-2.0, 0.5, 0.0), (-3.5, 1.5, 0.5)]
    drones = "".join(f"\n[[drone]]\nid = {i}\ninitial_position_m = [{5 + o[0]}, {o[1]}, 3.0]\n"
                     f"offset_m = [{o[0]}, {o[1]}, {o[2]}]\n" for i, o in enumerate(offsets))
    return parse_scenario(OFFSET_LEADER_SCENARIO.format(drones=drones), "offset_leader")


CHAIN_AND_PIN = [(0, 1), (0, 3), (1, 2), (2, 3)]  # (0, 3): drone 3 is pinned to the leader


def test_controller_labels_follow_the_names_swarm_gives() -> None:
    from swarm.compare import CONTROLLERS
    from swarm.sim import controller_name
    from web.names import long_label, short_label, split_controller

    for name, (kind, coupling) in CONTROLLERS.items():
        assert controller_name(kind, coupling, 3) == name
        assert split_controller(name) == (kind, coupling)
    assert short_label("decentralised_ladrc") == "dec LADRC"
    assert long_label("decentralised_pd") == "decentralised PD"
    assert short_label("consensus_smc") == "cons SMC"  # a kind compare does not run
    assert long_label(controller_name("ladrc", "decentralised", 1)) == "ladrc"  # one drone


def test_a_decentralised_run_is_labelled_decentralised(tmp_path: Path, server: Any) -> None:
    """A run of ``simulate(..., coupling="decentralised")`` written by swarm.report is
    shown as decentralised: the panel, and the compare legends, from its manifest."""
    from swarm.report import write_run
    from swarm.scenario import parse_scenario
    from swarm.sim import simulate

    scenario = parse_scenario(wh.SMALL_PATH_SCENARIO.format(duration=1.0))
    out = write_run(simulate(scenario, coupling="decentralised"), tmp_path / "dec",
                    plots=False)
    src = ReplaySource(out)
    assert src.controller == "decentralised_ladrc"
    view = SwarmView(server, src, playing=False)
    assert view.txt_ctrl.value == "decentralised_ladrc"
    assert src.edges == [(0, 1), (0, 2)]  # the manifest's graph (swarm.report.graph_edges)


def test_a_decentralised_launch_is_labelled_decentralised() -> None:
    """``swarm launch --coupling decentralised --web``: the live view names the
    controller as the run's manifest will (swarm.sim.controller_name), not consensus."""
    from swarm.scenario import load_scenario
    from web.app import live_on_bus, scenario_settings

    scenario = load_scenario(REPO / "scenarios" / "triangle_wind.toml")
    assert scenario_settings(scenario)["controller"] == "consensus_ladrc"
    assert scenario_settings(scenario, kind="pd", coupling="decentralised")[
        "controller"] == "decentralised_pd"
    callback = live_on_bus("127.0.0.1", 0, coupling="decentralised", announce=lambda _: None)
    view = callback(wh.FakeBus("tw"), scenario, "tw-dec")
    try:
        assert view.layers[0].source.controller == "decentralised_ladrc"
        assert view.txt_ctrl.value == "decentralised_ladrc"
    finally:
        view.close()


def test_edges_include_the_pinning_to_the_leader(tmp_path: Path) -> None:
    """The drawn graph is swarm.report.graph_edges (adjacency and pinning), for a live
    source given the scenario and for a replay whose manifest names no edges; not the
    scenario's edge list alone, nor a complete graph."""
    from swarm.report import graph_edges
    from swarm.scenario import scenario_to_toml
    from web.app import live_source, scenario_settings

    scenario = _offset_leader_scenario()
    assert sorted(map(tuple, graph_edges(scenario))) == [(1, 0), (2, 1), (3, 0), (3, 2)]
    assert scenario_settings(scenario)["edges"] == CHAIN_AND_PIN
    assert live_source(wh.FakeBus(), scenario).edges == CHAIN_AND_PIN
    assert LiveSource(wh.FakeBus(), scenario=scenario).edges == CHAIN_AND_PIN
    d = wh.write_run_dir(tmp_path / "r", n=3, scenario=False)
    # the same run, four drones and the chain's scenario, and no edges in the manifest
    with np.load(d / "trajectory.npz") as npz:
        arrays = dict(npz)
    for key in ("state", "reference", "rotor_speed", "wind", "disturbance_estimate",
                "alive"):
        arrays[key] = np.concatenate([arrays[key], arrays[key][:, -1:]], axis=1)
    arrays["drone_ids"] = np.arange(4)
    np.savez(d / "trajectory.npz", **arrays)
    (d / "scenario.toml").write_text(scenario_to_toml(scenario))
    assert ReplaySource(d).edges == CHAIN_AND_PIN
    (d / "scenario.toml").unlink()
    assert len(ReplaySource(d).edges) == 6  # no graph known: the guess, a complete graph


def test_slots_account_for_the_leader_offset() -> None:
    """Each drone's slot is the plan plus its offset from the leader's (turned with the
    path): the planned path puts the leader on the plan itself, and drones placed on
    their slots about the leader have no formation error."""
    from swarm.trajectory import evaluate
    from web.app import planned_path

    scenario = _offset_leader_scenario()
    off = np.array([d.offset_m for d in scenario.drones])
    assert np.linalg.norm(off[0]) > 1.0  # the leader's own offset is not zero
    pts = planned_path(scenario).reshape(400, 4, 3)
    t = np.linspace(0.0, scenario.duration_s, 400)
    plan = evaluate(scenario.trajectory, t)[:, 0:3]
    np.testing.assert_allclose(pts[:, 0], plan, atol=1e-9)  # the leader flies the plan
    # at t = 0 the circle heads along +y (90 deg): (dx, dy) turns to (-dy, dx)
    rel0 = off - off[0]
    np.testing.assert_allclose(pts[0] - plan[0],
                               np.column_stack([-rel0[:, 1], rel0[:, 0], rel0[:, 2]]),
                               atol=1e-6)
    for i in range(4):  # and the slots keep their distances all the way round
        np.testing.assert_allclose(np.linalg.norm(pts[:, i] - pts[:, 0], axis=1),
                                   np.linalg.norm(rel0[i]), atol=1e-9)
    # a live swarm exactly on those slots, about a leader off its plan, has no error
    bus = wh.FakeBus()
    src = LiveSource(bus, scenario=scenario)
    k = 123
    lead = plan[k] + np.array([0.3, -0.2, 0.1])
    for i in range(4):
        state = np.zeros(12)
        state[0:3] = lead + (pts[k, i] - pts[k, 0])
        bus.publish_state(wh.FakeStateMessage("unit", i, 1, float(t[k]), state, np.zeros(4),
                                              pts[k, i], np.full(4, 400.0),
                                              Flags.LEADER if i == 0 else 0))
    np.testing.assert_allclose(src.frame().formation, 0.0, atol=1e-9)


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
        bus.publish_state(_msg(0, tick, tick / 1000, flags=Flags.LEADER))
    bus.publish_state(_msg(1, 0, 0.0, flags=Flags.RESEND, i=1))
    bus.publish_state(_msg(1, 0, 0.0, flags=Flags.RESEND, i=1))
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
        bus.publish_state(_msg(i, 1, 0.02, i=i, flags=Flags.LEADER if i == 0 else 0))
    bus.publish_state(_msg(7, 1, 0.02))  # not one of ours
    np.testing.assert_array_equal(src.frame().alive, [True, True, False])
    bus.publish_state(_msg(1, 2, 0.04, flags=Flags.CRASHED, i=1))
    np.testing.assert_array_equal(src.frame().alive, [True, False, False])
    kinds = [(e.kind, e.drone_id) for e in src.events()]
    assert kinds == [("drone_lost", 2), ("drone_lost", 1)]
    bus.set_alive(2, True)
    assert src.frame().alive[2] and src.events()[-1].kind == "drone_back"


def test_live_formation_error_with_a_scenario() -> None:
    """With the scenario, the live source measures each drone against its slot about
    the flagged leader, as swarm.report does; without, it says it cannot."""
    report = pytest.importorskip("swarm.report")
    scenario = wh.synthetic_scenario()
    bus = wh.FakeBus()
    src = LiveSource(bus, scenario=scenario, history_dt=0.02)
    plain = LiveSource(bus)
    for k in range(150):  # 3 s at 50 Hz
        t = k * 0.02
        sample = wh.formation_at(t)
        for i in range(3):
            bus.publish_state(wh.make_message("unit", i, k, t, sample, i, i == 0))
    f = src.frame()
    expect = report.formation_errors(scenario, np.array([f.t]), f.positions[None])[0]
    np.testing.assert_allclose(f.formation, expect, atol=1e-9)
    assert f.formation[0] == 0.0 and f.formation[1] > 0.05
    h = src.history(None, window=2.0, max_points=40)
    truth = wh.formation_at(h.t)["state"][:, :, 0:3]
    np.testing.assert_allclose(h.formation, report.formation_errors(scenario, h.t, truth),
                               atol=0.02)
    np.testing.assert_allclose(h.formation_rms, np.sqrt((h.formation[:, 1:] ** 2).mean(axis=1)))
    assert src.formation_note is None
    assert plain.frame().formation is None and "no scenario" in plain.formation_note
    assert np.isnan(plain.history(None, 2.0, 40).formation).all()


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
    expect = error_norm(truth["state"][:, :, :3], truth["reference"])
    np.testing.assert_allclose(h.tracking, expect, atol=0.01)
    np.testing.assert_allclose(h.tracking_rms, swarm_rms(h.tracking))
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
    # no scenario: only the tracking error, and the chart says why
    assert view.metric == TRACKING and "no scenario" in view.plot_err.title
    assert view.dd_metric.options == (view.dd_metric.value,)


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
        # no scenario given: the live chart can only show, and says it shows, |p - r|
        _check_page(page, view.url, 3,
                    "Tracking error ‖p − r‖ [m] (no scenario: formation error unknown)")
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
        # the scenario came along, so the live chart shows the formation error
        assert src.scenario is scenario and src.formation_note is None
        assert f.formation[scenario.leader_index] == 0.0 and np.isfinite(f.formation).all()
        assert view.metric == FORMATION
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
