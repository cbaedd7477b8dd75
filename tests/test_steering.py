"""Steering: the steered point's law, the checks on setpoints, the log and its replay."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarm import cli, setpoints
from swarm.engine.sim import simulate
from swarm.formation.references import N_BASE, REF_FREE, reference_kernel
from swarm.formation.steering import Steering, SteerStats, acceleration, check
from swarm.link.messages import (
    MessageError,
    SteerMessage,
    decode_steer,
    encode_steer,
)
from swarm.scenario import Leader, load_scenario
from swarm.setpoints import Setpoint, SetpointKind

ROOT = Path(__file__).resolve().parent.parent
V, P = SetpointKind.VELOCITY, SetpointKind.POSITION
TAU = 0.02


def short(seconds: float = 12.0, **leader: object):
    s = load_scenario(ROOT / "scenarios" / "triangle_wind.toml")
    return replace(s, duration_s=seconds, leader=replace(s.leader, **leader))


def test_a_velocity_within_reach_is_reached_in_one_period():
    v0, w = np.array([0.5, 0.0, 0.0]), np.array([0.5, 0.02, 0.0])
    a = acceleration(np.zeros(3), v0, V, w, TAU, 3.0, 2.0)
    np.testing.assert_allclose(v0 + a * TAU, w, atol=1e-15)


def test_the_acceleration_and_the_speed_are_limited():
    a = acceleration(np.zeros(3), np.zeros(3), V, np.array([30.0, 40.0, 0.0]), TAU, 3.0, 2.0)
    assert np.linalg.norm(a) == pytest.approx(2.0)
    np.testing.assert_allclose(a / np.linalg.norm(a), [0.6, 0.8, 0.0])  # toward 3 m/s


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-20, 20), min_size=3, max_size=3),
       st.floats(0.5, 5.0), st.floats(0.5, 4.0))
def test_a_position_setpoint_is_reached_within_the_limits_and_held(target, speed, accel):
    s = short(1.0, max_speed_mps=speed, max_accel_mps2=accel)
    pilot = Steering(s, [Setpoint(0, 0, P, tuple(target))])
    ref = np.zeros(6)
    rows = []
    flight_s = float(np.linalg.norm(target)) / speed + 2.0 * speed / accel + 5.0  # and stop
    for k in range(int(flight_s / TAU)):
        rows.append(pilot.base(0, k * s.comm_every, ref))
    rows = np.array(rows)
    assert np.linalg.norm(rows[:, 3:6], axis=1).max() <= speed + 1e-9
    assert np.linalg.norm(rows[:, 6:9], axis=1).max() <= accel + 1e-9
    np.testing.assert_allclose(rows[-1, 0:3], target, atol=1e-6)
    np.testing.assert_allclose(rows[-1, 3:6], 0.0, atol=1e-6)
    # the arc of each period ends where the next one starts: r and r' continuous
    tau = s.comm_every * s.dt_s
    ends = rows[:-1, 0:3] + rows[:-1, 3:6] * tau + 0.5 * rows[:-1, 6:9] * tau * tau
    np.testing.assert_allclose(ends, rows[1:, 0:3], atol=1e-12)
    np.testing.assert_allclose(rows[:-1, 3:6] + rows[:-1, 6:9] * tau, rows[1:, 3:6],
                               atol=1e-12)


def test_the_free_reference_is_a_constant_acceleration_arc():
    base = np.zeros(N_BASE)
    base[0:10] = [1.0, 2.0, 3.0, 0.5, -0.5, 0.1, 0.2, 0.3, -0.4, 0.7]
    traj = np.full((20, 16), 9.0)  # (nothing of the plan is read)
    r, scratch = np.empty(10), np.empty(9)
    for j in (0, 7, 19):
        reference_kernel(traj, REF_FREE, base, j, 1e-3, r, scratch)
        tau = j * 1e-3
        np.testing.assert_allclose(r[0:3], base[0:3] + base[3:6] * tau
                                   + 0.5 * base[6:9] * tau * tau, atol=1e-15)
        np.testing.assert_allclose(r[3:6], base[3:6] + base[6:9] * tau, atol=1e-15)
        np.testing.assert_allclose(r[6:9], base[6:9], atol=0)
        assert r[9] == base[9]


def test_setpoints_are_never_trusted():
    s = short(steerable=(1,))
    stats = SteerStats()
    assert check(s, 7, V, (0, 0, 0), stats) is None  # no such drone
    assert check(s, 2, V, (0, 0, 0), stats) is None  # not steerable
    assert check(s, 0, P, (0, 0, 1e9), stats) is None  # beyond the coordinate limit
    assert check(s, 0, V, (0, float("nan"), 0), stats) is None
    assert check(s, 1, V, (30.0, 0.0, 40.0), stats) == pytest.approx((1.8, 0.0, 2.4))
    assert check(s, 0, P, (1.0, 2.0, 3.0), stats) == (1.0, 2.0, 3.0)
    assert stats.as_dict() == {"accepted": 2, "clamped": 1, "superseded": 0,
                               "unknown_drone": 1, "not_steerable": 1, "out_of_range": 2}


def test_the_last_setpoint_of_a_tick_counts():
    s = short()
    pilot = Steering(s, [Setpoint(3, 0, V, (1.0, 0, 0)), Setpoint(3, 0, V, (0, 1.0, 0))])
    assert pilot.stats.superseded == 1
    for k in range(5):
        pilot.base(0, k * s.comm_every, np.zeros(6))
    assert pilot.applied == [Setpoint(3, 0, V, (0, 1.0, 0))]


def test_the_message_round_trips_and_garbage_is_refused():
    msg = SteerMessage("run-1", 3, 2, (1.0, -2.0, 0.5), 7, 12.5)
    assert decode_steer(encode_steer(msg)) == msg
    raw = encode_steer(msg)
    kind_at = 8 + len("run-1") + 2  # (header, run id, u16 drone id)
    for bad in (raw[:-1], raw + b"x", raw[:kind_at] + b"\x09" + raw[kind_at + 1:]):
        with pytest.raises(MessageError):
            decode_steer(bad)
    nan = bytearray(raw)
    nan[-16:-8] = np.float64(np.nan).tobytes()
    with pytest.raises(MessageError, match="finite"):
        decode_steer(bytes(nan))


def test_a_steering_file_s_errors_name_the_line_and_the_key(tmp_path):
    s = short()
    f = tmp_path / "steering.jsonl"
    for text, match in (('{"tick": 1, "drone_id": 0, "kind": "velocity"}', r":1: value"),
                        ('\n{"tick": -1, "drone_id": 0, "kind": "velocity", "value": [0, 0, 0]}',
                         r":2: tick"),
                        ('{"tick": 1, "drone_id": 0, "kind": "fly", "value": [0, 0, 0]}',
                         r":1: kind"),
                        ('{"tick": 1, "drone_id": 2, "kind": "velocity", "value": [0, 0, 0]}',
                         r":1: drone_id: 2 is not steerable"),
                        ("[1, 2]", r":1: expected an object")):
        f.write_text(text)
        with pytest.raises(ValueError, match=match):
            setpoints.read(f, s.steerable_ids)
    sps = [Setpoint(4, 0, V, (1.0, 0.0, 0.0)), Setpoint(2, 0, P, (0.0, 3.0, 5.0))]
    setpoints.write(f, sps)
    assert setpoints.read(f, s.steerable_ids) == sorted(sps)


def test_the_followers_go_where_the_steered_leader_goes():
    s = short(20.0)
    sps = [Setpoint(300, 0, P, (0.0, 10.0, 6.0))]
    ours = simulate(s, steering=sps)
    np.testing.assert_allclose(ours.logs.state[-1, 0, 0:3], (0.0, 10.0, 6.0), atol=0.05)
    off = np.array([d.offset_m for d in s.drones])
    follow = ours.logs.state[-1, :, 0:3] - ours.logs.state[-1, 0, 0:3] - off
    assert np.abs(follow).max() < 0.05
    left = simulate(s, coupling="decentralised", steering=sps).logs.state[-1, :, 0:3]
    assert np.abs(left - left[0] - off)[1:].max() > 1.0  # on their slots of the plan


def test_a_replayed_log_flies_the_same_run_bit_for_bit(tmp_path):
    s = short(8.0)
    sps = [Setpoint(50, 0, V, (0.0, 1.0, 0.0)), Setpoint(50, 0, V, (1.0, 1.0, 0.0)),
           Setpoint(120, 0, P, (3.0, 3.0, 5.0)), Setpoint(130, 2, V, (0.0, 0.0, 0.0))]
    first = simulate(s, steering=sps)
    assert first.steering.stats.not_steerable == 1 and first.steering.stats.superseded == 1
    setpoints.write(tmp_path / "steering.jsonl", first.steering.applied)
    again = simulate(s, steering=setpoints.read(tmp_path / "steering.jsonl", s.steerable_ids))
    assert np.array_equal(first.logs.state, again.logs.state, equal_nan=True)
    assert not np.array_equal(first.logs.state, simulate(s).logs.state, equal_nan=True)


def test_swarm_run_steer_writes_the_log_and_refuses_a_bad_file(tmp_path, capsys):
    s = short(4.0)
    path = tmp_path / "s.toml"
    from swarm.scenario import scenario_to_toml

    path.write_text(scenario_to_toml(s))
    log = tmp_path / "in.jsonl"
    setpoints.write(log, [Setpoint(10, 0, V, (0.5, 0.0, 0.0))])
    out = tmp_path / "run"
    assert cli.main(["run", str(path), "--steer", str(log), "--out", str(out),
                     "--no-plots"]) == 0
    assert setpoints.read(out / "steering.jsonl") == setpoints.read(log)
    man = json.loads((out / "manifest.json").read_text())
    assert man["steering"]["accepted"] == 1
    log.write_text("not json\n")
    assert cli.main(["run", str(path), "--steer", str(log), "--no-plots"]) == 2
    assert "--steer: " in capsys.readouterr().err


def test_the_leader_table_keys_are_checked():
    with pytest.raises(ValueError, match=r"max_speed_mps"):
        Leader(max_speed_mps=0.0)
    s = load_scenario(ROOT / "scenarios" / "triangle_wind.toml")
    with pytest.raises(ValueError, match=r"leader\.steerable\[0\]: 9 is not a drone id"):
        replace(s, leader=Leader(steerable=(9,)))


def test_the_terminal_s_keys_change_the_velocity_setpoint():
    from swarm.link.steer import after_key, screen

    v = (0.0, 0.0, 0.0)
    for key in ("w", "KEY_UP", "a", "r", "x"):  # (x means nothing)
        v = after_key(v, key, 0.5)
    assert v == (1.0, 0.5, 0.5)
    assert after_key(v, "KEY_DOWN", 0.5) == (0.5, 0.5, 0.5)
    assert after_key(v, " ") == (0.0, 0.0, 0.0)
    assert after_key(v, "q") is None
    lines = screen("run-1", 0, v, None, 3)
    assert "+1.00   +0.50   +0.50" in lines[3] and "(3 sent)" in lines[3]
    assert lines[4] == "drone: not heard yet"


@pytest.mark.network  # swarm steer opens a Zenoh session
def test_swarm_steer_refuses_a_run_nobody_flies(capsys):
    from swarm.link.transport import free_tcp_endpoint

    hub = free_tcp_endpoint()  # (nothing listens there)
    assert cli.main(["steer", "no-such-run", "--connect", hub, "--wait", "0.3"]) == 2
    assert "no drone of run 'no-such-run'" in capsys.readouterr().err


@pytest.mark.network  # a viser server
def test_the_view_s_target_sends_where_it_is_dragged_to_the_leader():
    import viser

    from swarm.link.transport import InProcessHub
    from web.steer_target import SteerTarget

    s = short()
    hub = InProcessHub()
    view_bus, leader_bus = hub.bus("run-1"), hub.bus("run-1")
    got: list[SteerMessage] = []
    leader_bus.subscribe_steer(got.append)
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        target = SteerTarget(server, view_bus, "run-1", s, min_interval_s=60.0)
        from swarm.formation import trajectory

        first = trajectory.evaluate(s.trajectory, np.zeros(1))[0, 0:3]  # the leader's
        np.testing.assert_allclose(target.handle.position, first)
        for x in (1.0, 2.0, 3.0):  # a drag: the first move, then nothing for a minute
            target.handle.position = (x, 4.0, 5.0)
            target.moved()
        target.moved(final=True)  # where it ends, always
    finally:
        server.stop()
    assert [(m.drone_id, m.kind, m.value) for m in got] == [
        (s.formation.leader, P, (1.0, 4.0, 5.0)), (s.formation.leader, P, (3.0, 4.0, 5.0))]
    assert target.sent == 2


@pytest.mark.network  # a viser server
def test_the_view_s_target_follows_the_leader_s_reference_until_it_is_dragged():
    import viser

    from swarm.link.transport import InProcessHub
    from web.model import Frame
    from web.steer_target import SteerTarget

    s = short()
    lead = s.drone_ids.index(s.formation.leader)

    def frame(ref_lead: tuple[float, float, float]) -> Frame:
        n = len(s.drone_ids)
        ref = np.zeros((n, 3))
        ref[lead] = ref_lead
        return Frame(t=0.0, drone_ids=np.array(s.drone_ids), state=np.zeros((n, 12)),
                     reference=ref, rotor_speed=np.zeros((n, 4)), wind=np.zeros((n, 3)),
                     alive=np.ones(n, bool), leader=s.formation.leader)

    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        target = SteerTarget(server, InProcessHub().bus("run-1"), "run-1", s)
        target.follow(frame((3.0, -2.0, 4.5)))  # the plan took the leader on
        np.testing.assert_allclose(target.handle.position, (3.0, -2.0, 4.5))
        target.follow(frame((np.nan, 0.0, 0.0)))  # (nothing known: it stays)
        np.testing.assert_allclose(target.handle.position, (3.0, -2.0, 4.5))
        others = frame((0.0, 0.0, 0.0))
        others.drone_ids[:] = 99  # (a frame without the leader: it stays)
        target.follow(others)
        np.testing.assert_allclose(target.handle.position, (3.0, -2.0, 4.5))
        target.handle.position = (5.0, 5.0, 5.0)  # dragged there: it stays where it was sent
        target.moved(final=True)
        target.follow(frame((3.0, -2.0, 4.5)))
        np.testing.assert_allclose(target.handle.position, (5.0, 5.0, 5.0))
    finally:
        server.stop()


def test_a_scenario_s_recorded_steering_is_found_beside_it_and_checked(tmp_path, monkeypatch):
    from swarm.scenario import ScenarioError, scenario_to_toml

    s = short(4.0, steering="mine.jsonl")
    monkeypatch.chdir(tmp_path)
    (tmp_path / "elsewhere").mkdir()
    path = tmp_path / "elsewhere" / "s.toml"
    text = scenario_to_toml(s)
    path.write_text(text)
    with pytest.raises(ScenarioError, match=r"s\.toml: leader\.steering: .*mine\.jsonl: cannot "):
        load_scenario(path)
    setpoints.write(tmp_path / "elsewhere" / "mine.jsonl", [Setpoint(10, 0, V, (0.5, 0, 0))])
    got = load_scenario(path)  # (from another folder: found beside the scenario)
    assert got.leader.steering == str(tmp_path / "elsewhere" / "mine.jsonl")
    assert simulate(got).steering.applied == setpoints.read(got.leader.steering)
    (tmp_path / "elsewhere" / "mine.jsonl").write_text('{"tick": 1}\n')
    with pytest.raises(ScenarioError, match=r"leader\.steering: .*mine\.jsonl:1: drone_id"):
        load_scenario(path)
