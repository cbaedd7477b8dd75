"""The web view (web/view.py, web/scene.py) without a browser: a ``SwarmView`` on a real
viser server (``network``), stepped by hand, its scene nodes and charts read back, for
replays, compare runs, and runs the simulator wrote (conftest's ``swarm_run`` and
``swarm_compare``; the first compiles numba kernels, 20-40 s)."""

from __future__ import annotations

import itertools
import json
import math
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import viser
import viser.uplot
import web_helpers as wh

from web.geometry import LABEL_HEIGHT, LABEL_LIFT
from web.model import FORMATION, TRACKING
from web.replay import CompareSource, ReplaySource, RunFormatError, is_compare_dir, load_source
from web.scene import DEAD_COLOR, EDGE_DEAD_COLOR, assign_array
from web.view import SwarmView

pytestmark = pytest.mark.network  # every test here serves the view on a viser server


def _centroid(frame: Any) -> np.ndarray:
    return frame.alive_positions.mean(axis=0)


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


def test_assign_arrays_sends_several_properties_in_one_message(server: Any) -> None:
    from web.scene import assign_arrays

    verts, faces = np.eye(3, dtype=np.float32), np.array([[0, 1, 2]], dtype=np.uint32)
    h = server.scene.add_batched_meshes_simple(
        "/assign_many", verts, faces, np.tile([1.0, 0, 0, 0], (2, 1)), np.zeros((2, 3)))
    sent: list[Any] = []
    api = h._impl.api
    queue = api._queue_scene_message
    api._queue_scene_message = lambda msg: (sent.append(msg), queue(msg))
    try:
        xyz = np.full((2, 3), 4.0, dtype=np.float32)
        wxyz = np.tile(np.array([0.0, 1.0, 0.0, 0.0], dtype=np.float32), (2, 1))
        assign_arrays(h, {"batched_positions": xyz, "batched_wxyzs": wxyz})
        assert len(sent) == 1 and set(sent[0].updates) == {"batched_positions",
                                                            "batched_wxyzs"}
        assert np.array_equal(h.batched_positions, xyz)
        assert np.array_equal(h.batched_wxyzs, wxyz)
        sent.clear()  # another shape: viser's own setter, a message each
        assign_arrays(h, {"batched_positions": np.zeros((3, 3), dtype=np.float32),
                          "batched_wxyzs": np.tile(wxyz[:1], (3, 1))})
        assert h.batched_positions.shape == (3, 3) and len(sent) == 2
    finally:
        api._queue_scene_message = queue


def test_assign_plot_data_stores_and_sends_what_the_setter_would(server: Any) -> None:
    """One update message of the chart's data, float64 and contiguous (viser's setter
    casts each series to float64; a column of a history is a strided view), kept as the
    chart's state for a client that connects later."""
    from viser.infra._messages import Message

    from web.scene import assign_plot_data

    h = server.gui.add_uplot((np.zeros(1), np.zeros(1)), (viser.uplot.Series(label="x"),
                                                          viser.uplot.Series(label="y")))
    sent: list[Any] = []
    ws = h._impl.gui_api._websock_interface
    queue = ws.queue_message
    ws.queue_message = lambda msg: (sent.append(msg), queue(msg))
    try:
        table = np.arange(12.0).reshape(6, 2)
        assign_plot_data(h, (np.arange(6, dtype=np.float32), table[:, 1]))
    finally:
        ws.queue_message = queue
    assert len(sent) == 1 and isinstance(sent[0], Message)
    x, y = sent[0].updates["data"]
    assert x.dtype == y.dtype == np.float64 and y.flags.c_contiguous
    np.testing.assert_array_equal(y, table[:, 1])
    assert h.data[1] is y  # (the state a later client gets)
    h.remove()
    with pytest.raises(RuntimeError, match="removed"):  # (viser's setter says so)
        assign_plot_data(h, (np.zeros(2), np.zeros(2)))


def test_labels_follow_a_flying_formation_by_one_frame(run_dir: Path, server: Any) -> None:
    """A formation that flies on moves the frame the labels hang from, not the labels;
    a drone that moves within the formation by more than the tolerance gets its label
    sent again, and only it."""
    import dataclasses

    from web.scene import LABEL_TOLERANCE

    view = SwarmView(server, ReplaySource(run_dir), playing=False)
    layer = view.layers[0]
    view.clock.seek(5.0)
    view.step()
    f = ReplaySource(run_dir).frame(5.0)
    layer.update_labels(f)
    before = {d: np.array(layer.labels[d].position) for d in layer.ids}
    where = {d: layer.label_position(d) for d in layer.ids}
    moved = f.state.copy()
    moved[:, 0:3] += [3.0, -2.0, 0.5]  # the whole formation, rigidly
    layer.update_labels(dataclasses.replace(f, state=moved))
    for d in layer.ids:
        np.testing.assert_array_equal(layer.labels[d].position, before[d])  # not sent
        np.testing.assert_allclose(layer.label_position(d), where[d] + [3.0, -2.0, 0.5],
                                   atol=1e-5)
    alone = moved.copy()
    # drone 1 within it: its place moves by 2/3 of that, the others' by 1/3 (the centre)
    alone[1, 0] += 2 * LABEL_TOLERANCE * layer._label_height
    layer.update_labels(dataclasses.replace(f, state=alone))
    np.testing.assert_allclose(layer.label_position(1)[:2], alone[1, 0:2], atol=1e-5)
    assert not np.allclose(layer.labels[1].position, before[1])
    for d in (0, 2):  # within the tolerance: kept
        off = layer.label_position(d)[:2] - alone[d, 0:2]
        assert np.abs(off).max() <= LABEL_TOLERANCE * layer._label_height
        np.testing.assert_array_equal(layer.labels[d].position, before[d])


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
    np.testing.assert_allclose(layer.label_position(1)[:2], f.positions[1, :2], atol=1e-6)
    # labels sized and lifted by the nearest-neighbour distance, so neighbours' stay apart
    nn = min(np.linalg.norm(f.positions[i] - f.positions[j]) for i in range(3)
             for j in range(3) if i != j)
    assert layer.labels[1].font_size_mode == "scene"
    height = layer.labels[1].font_scene_height
    assert height == pytest.approx(min(LABEL_HEIGHT * nn, 0.15 * view.cfg.drone_size))
    assert layer.label_position(1)[2] - f.positions[1, 2] == pytest.approx(LABEL_LIFT * nn)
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


@pytest.mark.slow  # swarm_run is a `swarm run` subprocess
def test_replay_of_a_swarm_run_charts_its_formation_error(swarm_run: Path,
                                                          server: Any) -> None:
    """The default chart of a ``swarm run`` replay is swarm.analysis.report's formation error (path
    frame), its RMS the one metrics.json reports; the other choice is |p - r|."""
    from dataclasses import replace

    report = pytest.importorskip("swarm.analysis.report")
    from swarm.scenario import load_scenario

    scenario = load_scenario(swarm_run / "scenario.toml")
    assert scenario.formation.frame == "path"
    with np.load(swarm_run / "trajectory.npz") as npz:
        t, state, ref, alive = npz["t"], npz["state"], npz["reference"], npz["alive"]
    pos = state[:, :, 0:3]
    lead = np.full(len(t), scenario.leader_index)  # (swarm run: the leader never changes)
    expect = report.formation_errors(scenario, t, pos, lead, alive)
    # the slots turn at the corner: a world-frame reading would be another measure
    world = replace(scenario, formation=replace(scenario.formation, frame="world"))
    assert np.nanmax(np.abs(report.formation_errors(world, t, pos, lead, alive) - expect)) > 0.5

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
    """``swarm.analysis.compare.compare`` writes one run per controller of the 2 x 2 design; the
    replay shows each, labelled, with one RMS curve per controller."""
    from swarm.analysis.compare import CONTROLLERS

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


def test_a_replay_marks_actions_and_faults_on_its_time_slider(run_dir: Path,
                                                              server: Any) -> None:
    """The cockpit's actions (from events.jsonl, kind "action") and the faults are marked
    at their times; one mark a time, a loss taken as an action once."""
    with (run_dir / "events.jsonl").open("a") as f:
        for line in ({"t": 3.0, "kind": "action", "action": "gust", "detail": "a gust"},
                     {"t": 3.0, "kind": "action", "action": "shape", "detail": "a shape"},
                     {"t": 12.0, "kind": "action", "action": "lose", "drone_id": 2,
                      "detail": "drone 2 lost (browser)"},
                     {"t": 7.5, "kind": "start", "detail": "not marked"}):
            f.write(json.dumps(line) + "\n")
    view = SwarmView(server, ReplaySource(run_dir), playing=False)
    shown = [(m.value, m.label) for m in view.sl_time._impl.props._marks]  # (as sent)
    assert shown == [(3.0, "gust, shape"), (12.0, "lose")]
