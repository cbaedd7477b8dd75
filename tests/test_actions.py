"""Actions on a run (:mod:`swarm.actions`): what they fold into a scenario, their file
form and its errors, the named shapes, the gust that starts at a point, and the gate
message that carries them (:class:`swarm.link.messages.GateMessage`)."""

from __future__ import annotations

import itertools
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from swarm import actions
from swarm.engine.sim import simulate
from swarm.link.messages import GateMessage, MessageError, decode_gate, encode_gate
from swarm.link.transport import InProcessHub
from swarm.link.transport.keys import gate_key
from swarm.model.wind import WindConfig, WindField
from swarm.model.wind.gusts import GustConfig
from swarm.scenario import Scenario, load_scenario

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def tri() -> Scenario:
    return replace(load_scenario(ROOT / "scenarios" / "triangle_wind.toml"), duration_s=8.0)


def _some(s: Scenario) -> list[actions.Action]:
    n = len(s.drones)
    return [actions.gust(s, 60, (1.0, -2.0, 1.5), 30.0, 4.0),
            actions.shape(s, 90, actions.named_shape("column", n, s.leader_index, 2.0), 1.5),
            actions.lose(200, s.drone_ids[-1])]


def test_actions_fold_into_the_scenarios_own_events_once(tri: Scenario) -> None:
    acts = _some(tri)
    s = actions.amend(tri, acts)
    t = [a.tick * tri.comm_every * tri.dt_s for a in acts]
    assert s.wind.gusts[-1].start_s == t[0] and s.wind.gusts[-1].from_origin
    assert s.formation.changes[-1].t_s == t[1]
    assert s.losses[-1].t_s == t[2] and s.losses[-1].drone == tri.drone_ids[-1]
    # idempotent: a run's scenario as flown, given with its events, is the same run
    assert actions.amend(s, acts) == s
    # a change lands in time order among the scenario's own
    early = actions.shape(tri, 10, [d.offset_m for d in tri.drones], 1.0)
    assert [c.t_s for c in actions.amend(s, [early]).formation.changes] == [0.2, t[1]]


def test_an_action_the_scenario_cannot_fly_is_refused_with_its_tick(tri: Scenario) -> None:
    with pytest.raises(ValueError, match=r"action at tick 120 \(lose\): .*lost twice"):
        actions.amend(tri, [actions.lose(100, 1), actions.lose(120, 1)])
    with pytest.raises(ValueError, match=r"action at tick 100000 \(lose\): .*past the run"):
        actions.amend(tri, [actions.lose(100_000, 1)])
    with pytest.raises(ValueError, match=r"\(shape\): .*expected 3 offsets"):
        actions.amend(tri, [actions.shape(tri, 10, [(0.0, 0.0, 0.0)], 1.0)])
    with pytest.raises(ValueError, match=r"\(lose\): .*9 is not a drone id"):
        actions.amend(tri, [actions.lose(10, 9)])


def test_the_file_form_round_trips_and_its_errors_name_line_and_key(
        tri: Scenario, tmp_path: Path) -> None:
    acts = _some(tri)
    path = tmp_path / "events.jsonl"
    lines = [{"kind": "start", "t": 0.0}, *(actions.as_event(tri, a, "test") for a in acts)]
    path.write_text("".join(json.dumps(x) + "\n" for x in reversed(lines)))
    assert actions.read(path, tri) == acts  # (in tick order, the other events skipped)
    for bad, says in [({"action": "lose", "tick": 3}, "drone_id: missing"),
                      ({"action": "gust", "tick": -1, "origin_m": [0, 0, 0], "heading_deg": 0,
                        "amplitude_mps": 1}, "tick: expected a whole number"),
                      ({"action": "fly", "tick": 1}, "action: expected one of"),
                      ({"action": "gust", "tick": 1, "origin_m": [0, 0], "heading_deg": 0,
                        "amplitude_mps": 1}, "origin_m: expected 3 numbers"),
                      ({"action": "gust", "tick": 1, "origin_m": [0, 0, 0], "heading_deg": 0,
                        "amplitude_mps": 99}, "amplitude_mps")]:
        path.write_text(json.dumps({"kind": "start"}) + "\n"
                        + json.dumps({"kind": "action", **bad}) + "\n")
        with pytest.raises(ValueError, match=f"{path}:2: .*{says}"):
            actions.read(path, tri)


@pytest.mark.parametrize("name", actions.NAMED_SHAPES)
@pytest.mark.parametrize("n", [1, 2, 5, 12])
def test_named_shapes_seat_every_drone_apart_with_the_leader_at_the_anchor(
        name: str, n: int) -> None:
    leader, spacing, anchor = n // 2, 1.7, np.array([0.5, -1.0, 0.0])
    out = actions.named_shape(name, n, leader, spacing, anchor)
    assert out.shape == (n, 3)
    np.testing.assert_array_equal(out[leader], anchor)
    assert np.all(out[:, 0] <= anchor[0] + 1e-12)  # nobody ahead of the leader
    gaps = [np.linalg.norm(a - b) for a, b in itertools.combinations(out, 2)]
    if n > 1:  # no two share a seat, and the closest pair is exactly the spacing apart
        assert min(gaps) == pytest.approx(spacing)
    with pytest.raises(ValueError, match="shape: expected one of"):
        actions.named_shape("circle", n, 0, 1.0)


def test_a_gust_from_its_origin_blows_nowhere_upstream_and_never_before() -> None:
    """Closed form: downstream of the origin it is the 1-cosine front; upstream of it
    (and everywhere before start_s) nothing, where a plain gust blows there."""
    g = dict(start_s=2.0, origin_m=(1.0, 0.0, 0.0), heading_deg=0.0, speed_mps=4.0,
             amplitude_mps=3.0, direction=(0.0, 1.0, 0.0), half_length_m=2.0)
    born = WindField(WindConfig(gusts=(GustConfig(**g, from_origin=True),)), seed=0)
    plain = WindField(WindConfig(gusts=(GustConfig(**g),)), seed=0)
    xs = np.linspace(-6.0, 8.0, 57)
    pts = np.stack([xs, np.zeros_like(xs), np.ones_like(xs)], axis=1)
    for t in (0.5, 1.9, 2.0, 2.6, 3.5):
        vb, vp = born.velocity(t, pts), plain.velocity(t, pts)
        up = xs < 1.0
        assert np.all(vb[up] == 0.0)
        np.testing.assert_array_equal(vb[~up], vp[~up])
        s = 4.0 * (t - 2.0) - (xs - 1.0)
        inside = (~up) & (s >= 0) & (s <= 4.0)
        np.testing.assert_allclose(vb[:, 1], np.where(inside, 1.5 * (1 - np.cos(math.pi * s / 2.0)),
                                                      0.0), atol=1e-12)
        if t < 2.0:
            assert np.all(vb == 0.0) and np.any(vp[up] != 0.0)


def test_a_gust_action_changes_nothing_before_its_tick(tri: Scenario) -> None:
    """The point of from_origin: a run that takes a gust at tick k flew the same as one
    without it up to k (so the gust can be thrown live)."""
    k = 100
    lead = np.array(tri.drones[tri.leader_index].initial_position_m)
    gusty = actions.amend(tri, [actions.gust(tri, k, lead + np.array([-1.0, 0.0, 0.0]), 0.0, 6.0)])
    a, b = simulate(tri).logs, simulate(gusty).logs
    row = k * tri.comm_every // tri.log_every
    np.testing.assert_array_equal(a.state[:row], b.state[:row])
    assert np.max(np.abs(a.state[row + 50:] - b.state[row + 50:])) > 1e-3


def test_the_gate_message_round_trips_and_bad_ones_are_counted_and_dropped() -> None:
    msg = GateMessage("run1", 7, 123, tuple(a.as_json() for a in _some(
        replace(load_scenario(ROOT / "scenarios" / "triangle_wind.toml"), duration_s=8.0))))
    data = encode_gate(msg)
    assert decode_gate(data) == msg
    for bad in (data[:20], data + b"]", data.replace(b"[{", b"[{{"),
                data[:-1] + b"NaN]"):
        with pytest.raises(MessageError):
            decode_gate(bad)
    hub = InProcessHub()
    a, b = hub.bus("run1"), hub.bus("run1")
    got: list[GateMessage] = []
    b.subscribe_gate(got.append)
    a.publish_gate(msg)
    a.publish_raw(gate_key("run1"), b"garbage")
    a.publish_raw(gate_key("run1"), encode_gate(replace(msg, run_id="other")))
    assert got == [msg]
    assert b.stats.malformed == 1 and b.stats.foreign_run == 1
