"""Formation geometry and metrics: slots in the path frame, errors against the current
leader, string stability, strict JSON."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from swarm.analysis import metrics, rundir
from swarm.analysis.report import (
    formation_errors,
    formation_metrics,
    spacing_errors,
    string_stability,
)
from swarm.engine.sim import RunResult, simulate
from swarm.formation.slots import slots_kernel, world_offsets
from swarm.formation.trajectory import T_HEADING, evaluate
from swarm.scenario import Trajectory, load_scenario

ROOT = Path(__file__).resolve().parent.parent


def test_slot_velocity_and_acceleration_are_the_derivatives_of_its_position():
    # A V slot 4 m behind and 2 m beside a lemniscate leader, turned with the heading:
    # S' and S'' (with the rotating frame's terms) against central differences.
    traj = Trajectory(kind="lemniscate", radius_m=10.0, period_s=30.0, start_s=1.0,
                      ramp_s=4.0)
    dt = 1e-3
    t = np.arange(6.0, 40.0, dt)  # after the ramp, where r'' is continuous
    rows = evaluate(traj, t)
    out = np.empty((t.size, 1, 9))
    for k in range(t.size):
        slots_kernel(rows[k], np.array([[-4.0, 2.0, 0.5]]), out[k])
    s = out[:, 0]
    fd_v = np.gradient(s[:, 0:3], dt, axis=0)[2:-2]
    fd_a = np.gradient(s[:, 3:6], dt, axis=0)[2:-2]
    # Central differences are O(dt^2 |S'''|): micrometres per second here.
    np.testing.assert_allclose(fd_v, s[2:-2, 3:6], atol=1e-4)
    np.testing.assert_allclose(fd_a, s[2:-2, 6:9], atol=1e-4)
    # The offset turns: at two headings 90 deg apart its world direction differs.
    assert np.ptp(rows[:, T_HEADING]) > 1.0


def test_world_offsets_turn_only_in_the_path_frame():
    s = load_scenario(ROOT / "scenarios" / "v7_lemniscate.toml")
    t = np.array([0.0, 20.0])
    path = world_offsets(s, t)
    world = world_offsets(replace(s, formation=replace(s.formation, frame="world")), t)
    offsets = np.array([d.offset_m for d in s.drones])
    np.testing.assert_array_equal(world[1], offsets)
    np.testing.assert_allclose(np.linalg.norm(path, axis=-1),
                               np.tile(np.linalg.norm(offsets, axis=-1), (2, 1)))
    h = evaluate(s.trajectory, t)[:, T_HEADING]
    c, sn = np.cos(h[1]), np.sin(h[1])
    np.testing.assert_allclose(path[1, 3, 0:2], [c * offsets[3, 0] - sn * offsets[3, 1],
                                                 sn * offsets[3, 0] + c * offsets[3, 1]])


def test_a_path_frame_v_turning_on_a_circle_holds_its_shape():
    # A V whose offsets are fixed in the world is sheared by every turn; in the path frame
    # (with the rotating frame's feed-forward) it keeps its shape round the circle.
    s = load_scenario(ROOT / "scenarios" / "v7_lemniscate.toml")
    circle = replace(s.trajectory, kind="circle", radius_m=8.0, period_s=30.0)
    s = replace(s, duration_s=40.0, trajectory=circle,
                wind=replace(s.wind, mean_speed_mps=0.0, turbulence="none"))
    s = _on_slots(s)
    m = formation_metrics(simulate(s))["swarm"]
    assert m["max_formation_error_m"] < 0.1
    # Flown as a world-frame V the followers are off the slots that turn with the path
    # once it has turned: the metric sees it.
    r = simulate(_on_slots(replace(s, formation=replace(s.formation, frame="world"))))
    assert not r.crashes
    e = formation_errors(s, r.logs.t, r.logs.state[:, :, 0:3], r.leader)
    assert np.nanmax(e[r.logs.t > 20.0]) > 1.0


def _on_slots(s):
    """``s`` with every drone starting on its slot about the path's first heading. (Far
    off its slot, a climb that saturates the rotors leaves no authority for attitude.)"""
    start = np.array(s.drones[0].initial_position_m) + world_offsets(s, np.zeros(1))[0]
    return replace(s, drones=tuple(replace(d, initial_position_m=tuple(p))
                                   for d, p in zip(s.drones, start.tolist(), strict=True)))


def _v7_with_losses(policy: str) -> tuple[RunResult, np.ndarray]:
    s = load_scenario(ROOT / "scenarios" / "v7_lemniscate.toml")
    s = replace(s, duration_s=30.0, formation=replace(s.formation, leader_loss=policy))
    r = simulate(s)
    t = r.logs.t
    alive = np.ones(r.logs.state.shape[:2], dtype=bool)
    # The leader is lost at 12 s and drone 4 at 20 s: their logged rows end there, as a
    # launch's do when a process is killed.
    for i, t_kill in ((s.leader_index, 12.0), (s.drone_ids.index(4), 20.0)):
        alive[t >= t_kill, i] = False
        r.logs.state[t >= t_kill, i] = np.nan
    # What the drones of a launch record at the leader's loss (a drone each, a tick apart).
    lost = s.formation.leader
    said = ([{"kind": "leader_change", "t": 12.0 + k * 0.02, "drone_id": s.formation.successor,
              "replaces": lost} for k in range(3)] if policy == "successor"
            else [{"kind": "hold", "t": 12.0, "drone_id": lost}])
    r.leader = rundir.leader_column(s, t, said)
    return r, alive


def test_formation_errors_after_losses_are_taken_against_the_successor():
    r, alive = _v7_with_losses("successor")
    s, t, pos = r.scenario, r.logs.t, r.logs.state[:, :, 0:3]
    lead = r.leader
    succ = s.drone_ids.index(s.formation.successor)
    assert (lead[t < 12.0] == s.leader_index).all() and (lead[t >= 12.0] == succ).all()
    e = formation_errors(s, t, pos, lead, alive)
    off = world_offsets(s, t)
    k, i = np.flatnonzero(t >= 25.0)[0], s.drone_ids.index(2)
    expected = np.linalg.norm(pos[k, i] - pos[k, succ] - (off[k, i] - off[k, succ]))
    assert e[k, i] == pytest.approx(expected, rel=1e-12)
    assert e[k, succ] == 0.0 and np.isnan(e[k, s.leader_index])
    assert np.isnan(e[k, s.drone_ids.index(4)])
    # Every figure is finite (survivors only) and the files are strict JSON.
    m = formation_metrics(r, alive=alive)
    assert np.isfinite(m["swarm"]["rms_formation_error_m"])
    assert m["drones"]["3"]["max_formation_error_m"] is not None
    text = rundir.dumps(m)
    assert "NaN" not in text and "Infinity" not in text
    json.loads(text, parse_constant=lambda c: pytest.fail(f"non-strict JSON constant {c}"))


def test_the_leader_column_takes_each_recorded_change_once_at_its_earliest():
    s = load_scenario(ROOT / "scenarios" / "v7_lemniscate.toml")
    t = np.arange(0.0, 10.0, 0.01)
    ids = list(s.drone_ids)
    first, second = s.formation.successor, next(i for i in ids if i not in
                                                  (s.formation.leader, s.formation.successor))
    said = [  # (three drones report the first change, a tick apart, out of order)
        {"kind": "leader_change", "t": 3.02, "drone_id": first, "replaces": s.formation.leader},
        {"kind": "leader_change", "t": 3.00, "drone_id": first, "replaces": s.formation.leader},
        {"kind": "drone_lost", "t": 2.5, "drone_id": 5},
        {"kind": "leader_change", "t": 6.0, "drone_id": second, "replaces": first},
        {"kind": "leader_change", "t": 3.04, "drone_id": first, "replaces": s.formation.leader},
        {"kind": "hold", "t": 8.0, "drone_id": second},
    ]
    lead = rundir.leader_column(s, t, said)
    want = np.select([t < 3.0 - 1e-9, t < 6.0 - 1e-9, t < 8.0 - 1e-9],
                     [s.leader_index, ids.index(first), ids.index(second)], -1)
    np.testing.assert_array_equal(lead, want)
    assert (rundir.leader_column(s, t, []) == s.leader_index).all()  # (no change)


def test_without_a_successor_there_is_no_formation_error_only_none():
    r, alive = _v7_with_losses("hold")
    lead = r.leader
    assert (lead[r.logs.t >= 12.0] == -1).all() and (lead[r.logs.t < 12.0] >= 0).all()
    e = formation_errors(r.scenario, r.logs.t, r.logs.state[:, :, 0:3], lead, alive)
    assert np.isnan(e[r.logs.t >= 12.0]).all()
    m = formation_metrics(r, window_start_s=12.0, alive=alive)
    assert m["swarm"]["rms_formation_error_m"] is None
    assert m["swarm"]["rms_tracking_error_m"] is not None


def test_separation_is_the_closest_two_drones_came_and_how_long_too_close():
    """Drone 1 flies straight at drone 0 (2 m away, 1 m/s, 1.5 s), drone 2 stays 10 m
    off: closest 0.5 m at the end; closer than 1 m for the last 0.5 s."""
    t = np.arange(151) * 0.01
    pos = np.zeros((t.size, 3, 3))
    pos[:, 1, 0] = 2.0 - t
    pos[:, 2, 0] = 10.0
    alive = np.ones((t.size, 3), dtype=bool)
    sep = metrics.separation(t, pos, alive, 1.0)
    assert sep["min_m"] == pytest.approx(0.5) and sep["pair"] == (0, 1)
    assert sep["t_s"] == pytest.approx(1.5)
    assert sep["time_below_s"] == pytest.approx(0.5)  # (t > 1 s: 50 samples of 10 ms)
    assert sep["per_pair_m"][1, 2] == pytest.approx(8.0) and np.isnan(sep["per_pair_m"][0, 0])
    np.testing.assert_allclose(sep["per_drone_m"], [0.5, 0.5, 8.0])
    # Only while both are alive: drone 1 lost after 1.2 s comes no closer than 0.8 m.
    alive[t > 1.2 + 1e-9, 1] = False
    sep = metrics.separation(t, pos, alive, 1.0)
    assert sep["min_m"] == pytest.approx(0.8) and sep["time_below_s"] == pytest.approx(0.2)
    assert metrics.separation(t, pos[:, :1], alive[:, :1], 1.0)["min_m"] is None


def test_metrics_json_reports_the_separation_of_every_pair():
    s = load_scenario(ROOT / "scenarios" / "triangle_wind.toml")
    r = simulate(replace(s, duration_s=8.0))
    m = formation_metrics(r)
    pos = r.logs.state[:, :, 0:3]
    ids = s.drone_ids
    brute = {f"{ids[i]}-{ids[j]}": float(np.linalg.norm(pos[:, i] - pos[:, j], axis=1).min())
             for i in range(3) for j in range(i + 1, 3)}
    assert m["swarm"]["separation_by_pair_m"] == pytest.approx(brute, rel=1e-12)
    assert m["swarm"]["min_separation_m"] == pytest.approx(min(brute.values()), rel=1e-12)
    assert m["swarm"]["separation_threshold_m"] == s.formation.min_separation_m
    # (a 1.5 m triangle: nobody comes near the 0.5 m default)
    assert m["swarm"]["time_below_separation_s"] == 0.0
    for d in ids:
        assert m["drones"][str(d)]["min_separation_m"] == pytest.approx(
            min(v for k, v in brute.items() if str(d) in k.split("-")), rel=1e-12)
    json.loads(rundir.dumps(m), parse_constant=lambda c: pytest.fail(f"non-strict {c}"))


def test_string_gain_is_the_largest_growth_between_successive_hop_levels():
    hop = np.array([0, 1, 1, 2, 2, 3])
    got = string_stability({0: None, 1: 0.1, 2: 0.2, 3: 0.3, 4: 0.1, 5: 0.15}, hop)
    assert got["max_formation_error_by_hop_m"] == {"1": 0.2, "2": 0.3, "3": 0.15}
    assert got["string_gain"] == pytest.approx(1.5)
    assert string_stability({0: None, 1: 0.1}, np.array([0, 1]))["string_gain"] is None
    # Spacing errors halving at every hop: a gain and a fitted growth of 1/2.
    chain = np.arange(5)
    got = string_stability({i: None for i in range(5)}, chain,
                           {0: None, 1: 0.8, 2: 0.4, 3: 0.2, 4: 0.1})
    assert got["spacing_gain"] == pytest.approx(0.5)
    assert got["spacing_growth_per_hop"] == pytest.approx(0.5)
    assert got["string_gain"] is None


def test_spacing_errors_are_the_distance_from_the_slot_the_talkers_give():
    s = load_scenario(ROOT / "scenarios" / "v7_lemniscate.toml")
    s = replace(s, formation=replace(s.formation, frame="world"))
    t = np.zeros(1)
    pos = np.array([d.offset_m for d in s.drones], dtype=float)[None] + 3.0
    pos[0, s.drone_ids.index(3)] += [0.0, 0.5, 0.0]  # 3 is off its slot behind 1 ...
    e = spacing_errors(s, t, pos)
    assert np.isnan(e[0, s.leader_index])
    assert e[0, s.drone_ids.index(3)] == pytest.approx(0.5)
    assert e[0, s.drone_ids.index(5)] == pytest.approx(0.5)  # ... and 5 behind it too
    assert e[0, s.drone_ids.index(1)] == pytest.approx(0.0, abs=1e-12)
    alive = np.ones((1, len(s.drones)), dtype=bool)
    alive[0, s.drone_ids.index(3)] = False
    assert np.isnan(spacing_errors(s, t, pos, alive)[0, s.drone_ids.index(5)])


def test_strict_json_turns_non_finite_numbers_into_null():
    text = rundir.dumps({"a": float("nan"), "b": [np.float64(np.inf), np.int64(2)]}, None)
    assert text == '{"a": null, "b": [null, 2]}'
