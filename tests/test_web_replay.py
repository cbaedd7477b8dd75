"""The web view's replay sources (web/replay.py) and its playback clock: a run directory
read back, interpolated, and refused with a message when malformed; no server."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import web_helpers as wh

from swarm.analysis import rundir
from swarm.analysis.rundir import read_run
from web.clock import PlaybackClock
from web.model import FORMATION, TRACKING, swarm_rms
from web.replay import ReplaySource, RunFormatError, load_source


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
    report = pytest.importorskip("swarm.analysis.report")
    src = ReplaySource(run_dir)
    assert src.formation_note is None  # the synthetic run has its scenario.toml
    h = src.history(10.0, 4.0, max_points=50)
    assert len(h.t) <= 50 and h.t[-1] == pytest.approx(10.0) and h.t[0] >= 6.0 - 1e-9
    assert h.tracking.shape == (len(h.t), 3) and h.positions.shape == (len(h.t), 3, 3)
    np.testing.assert_allclose(h.tracking_rms, swarm_rms(h.tracking))  # all alive before 12 s
    # formation error: swarm.analysis.report's; its RMS over the followers (the leader's is zero)
    k = np.searchsorted(src.t, h.t)
    scenario = wh.synthetic_scenario()
    lead = rundir.leader_column(scenario, src.t, read_run(run_dir).events)  # (no change)
    np.testing.assert_allclose(h.formation, report.formation_errors(
        scenario, src.t, src.state[:, :, 0:3], lead, src.alive)[k])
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
    """The run is read by swarm.analysis.rundir.read_run; what it cannot read is a RunFormatError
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
