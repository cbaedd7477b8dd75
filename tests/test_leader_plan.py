"""``formation.plan = "leader"``: followers that are not told the plan."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from swarm import cli
from swarm.analysis.metrics import formation_error
from swarm.control.layout import N_REF
from swarm.engine.sim import simulate
from swarm.formation import consensus
from swarm.formation.references import (
    N_BASE,
    REF_FREE,
    REF_FREE_TURNING,
    References,
    reference_kernel,
)
from swarm.formation.slots import slots_kernel, world_offsets
from swarm.formation.trajectory import T_HEADING
from swarm.scenario import Formation, ScenarioError, load_scenario, parse_scenario
from swarm.setpoints import Setpoint, SetpointKind

ROOT = Path(__file__).resolve().parent.parent


def told_only_the_leader(name: str = "v5_corners", seconds: float = 6.0):
    s = load_scenario(ROOT / "scenarios" / f"{name}.toml")
    return replace(s, duration_s=seconds,
                   formation=replace(s.formation, plan="leader", frame="world"))


def _exchanged(s, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.normal(size=(len(s.drones), 9)) * 3.0


def test_a_follower_s_rows_do_not_depend_on_the_plan():
    s = told_only_the_leader()
    other = replace(s, trajectory=replace(s.trajectory, waypoints_m=(
        (0.0, 0.0, 5.0), (-9.0, 4.0, 8.0))))  # another plan altogether
    kin = _exchanged(s, 1)
    a, b = References(s), References(other)
    for step in (0, s.comm_every, 7 * s.comm_every):
        _, mode_a, base_a = a.rows(step, s.comm_every, kin)
        _, mode_b, base_b = b.rows(step, s.comm_every, kin)
        f = a.graph.follower_index
        assert np.array_equal(mode_a[f], mode_b[f]) and np.array_equal(base_a[f], base_b[f])
        assert (mode_a[f] == REF_FREE).all()
        yaws = [s.drones[i].initial_yaw_rad for i in f]
        assert np.array_equal(base_a[f, 9], yaws)  # (its own heading, not the plan's)


def test_a_follower_s_point_is_its_talkers_offset_by_its_slot():
    s = told_only_the_leader()
    kin = _exchanged(s, 2)
    _, _, base = References(s).rows(0, s.comm_every, kin)
    off = np.array([d.offset_m for d in s.drones])
    for listener, talker in s.formation.edges:  # (each listens to one drone here)
        i, j = s.drone_ids.index(listener), s.drone_ids.index(talker)
        np.testing.assert_allclose(base[i, 0:3], kin[j, 0:3] - off[j] + off[i], atol=1e-12)
        np.testing.assert_allclose(base[i, 3:9], kin[j, 3:9], atol=0)


@pytest.mark.parametrize("heard", [None, (True, False, True, True, True),
                                   (True, True, False, False, True)])
def test_a_drone_process_rows_equal_the_in_process_ones_bit_for_bit(heard):
    s = told_only_the_leader()
    mask = None if heard is None else np.array(heard)
    together = References(s)
    alone = [References(s) for _ in s.drones]
    for k in range(4):
        kin = _exchanged(s, 10 + k)
        _, mode, base = together.rows(k * s.comm_every, s.comm_every, kin, mask)
        for i, refs in enumerate(alone):
            _, m, b = refs.row(i, k * s.comm_every, s.comm_every, kin, mask)
            assert m[0] == mode[i] and np.array_equal(b[0], base[i]), (k, i)


def test_the_formation_follows_a_steered_leader_without_the_plan():
    s = told_only_the_leader("triangle_wind", 25.0)
    to = (0.0, 10.0, 6.0)
    r = simulate(s, steering=[Setpoint(300, 0, SetpointKind.POSITION, to)])
    off = np.array([d.offset_m for d in s.drones])
    np.testing.assert_allclose(r.logs.state[-1, 0, 0:3], to, atol=0.05)
    assert np.abs(r.logs.state[-1, :, 0:3] - r.logs.state[-1, 0, 0:3] - off).max() < 0.05


def test_decentralised_control_cannot_fly_it(tmp_path, capsys):
    from swarm.scenario import scenario_to_toml

    s = told_only_the_leader(seconds=1.0)
    path = tmp_path / "s.toml"
    path.write_text(scenario_to_toml(s))
    for argv in (["run", str(path), "--coupling", "decentralised"], ["compare", str(path)]):
        assert cli.main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert "\n" not in err and "formation.plan: 'leader'" in err
    with pytest.raises(ValueError, match=r"formation\.plan"):
        References(s, "decentralised")


def test_the_plan_of_the_leader_alone_takes_the_pva_law():
    text = (ROOT / "scenarios" / "triangle_wind.toml").read_text().replace(
        "[formation]\n", '[formation]\nplan = "leader"\nlaw = "pv"\n')
    with pytest.raises(ScenarioError, match=r"formation\.plan: 'leader' flies the pva law"):
        parse_scenario(text, "t.toml")
    assert Formation(plan="leader", frame="path").frame == "path"


# --- the path frame: the leader's heading travels on the wire ---------------------------

def turning(seconds: float = 6.0, waypoints=None):
    """``v5_corners`` (offsets in the path frame) told only the leader; ``waypoints``:
    another path for it."""
    s = load_scenario(ROOT / "scenarios" / "v5_corners.toml")
    traj = s.trajectory if waypoints is None else replace(s.trajectory, waypoints_m=waypoints)
    return replace(s, duration_s=seconds, trajectory=traj,
                   formation=replace(s.formation, plan="leader"))


def _on_their_slots(s, refs: References, t: float) -> tuple[np.ndarray, np.ndarray]:
    """Every drone exactly on its slot of the plan at time ``t`` ``(N, 9)``, and the
    plan's heading and rate ``(N, 2)`` as each would send it."""
    row = refs._evaluate(np.array([t]))[0]
    slots = np.empty((len(s.drones), 9))
    slots_kernel(row, refs._rel, slots)
    return slots, np.tile(row[T_HEADING:T_HEADING + 2], (len(s.drones), 1))


def test_followers_told_the_heading_fly_their_slots_as_the_plan_turns():
    """Closed form: talkers on their slots, sending the plan's heading, put each follower
    on its slot (position, velocity and, at the chunk's start, acceleration but the
    heading's own acceleration, which is not sent), as the plan turns a corner."""
    s = turning(40.0)
    refs = References(s)
    rows = refs._evaluate(np.arange(s.steps) * s.dt_s)
    k = int(np.argmax(np.abs(rows[:, T_HEADING + 1])))  # the fastest turn
    assert abs(rows[k, T_HEADING + 1]) > 0.1  # (it turns, in rad/s)
    kin, headings = _on_their_slots(s, refs, k * s.dt_s)
    f = refs.graph.follower_index
    for i in f:
        js, wi = consensus.talker_weights(refs.graph, i)
        mode, base = np.empty(1, dtype=np.int64), np.zeros(N_BASE)
        refs._follow_turning(i, k, js, wi, kin, headings, mode, base)
        assert mode[0] == REF_FREE_TURNING
        r, scratch = np.empty(N_REF), np.empty(9)
        reference_kernel(rows[k:k + 1], mode[0], base, 0, s.dt_s, r, scratch)
        np.testing.assert_allclose(r[0:6], kin[i, 0:6], atol=1e-9)
        al = rows[k, T_HEADING + 2]
        o = np.hypot(*refs._rel[i, 0:2])  # the heading's acceleration is not sent:
        assert np.abs(r[6:9] - kin[i, 6:9]).max() <= abs(al) * o + 1e-9


def test_a_mean_heading_across_plus_minus_pi_is_the_one_between():
    """Two talkers at headings -pi + e and pi - e (2e apart) tell a follower whose own
    heading is half a turn away a heading of +-pi, not 0."""
    s = turning()
    refs = References(s)
    i = refs.graph.follower_index[0]
    kin, _ = _on_their_slots(s, refs, 0.0)
    e, heads = 0.01, np.zeros((len(s.drones), 2))
    heads[0, 0], heads[1, 0] = -np.pi + e, np.pi - e
    mode, base = np.empty(1, dtype=np.int64), np.zeros(N_BASE)
    refs._follow_turning(i, 0, np.array([0, 1]), np.full(2, 0.5), kin, heads, mode, base)
    assert abs(abs(base[10]) - np.pi) < 1e-12


@pytest.mark.parametrize("heard", [None, (True, False, True, True, True),
                                   (True, True, False, False, True)])
def test_in_the_path_frame_a_drone_process_rows_equal_the_in_process_ones(heard):
    """Each process is told its talkers' headings by their messages (their
    :meth:`References.frame_heading`, as they send it); the rows are the in-process
    engine's to the bit."""
    s = turning()
    mask = None if heard is None else np.array(heard)
    together = References(s)
    alone = [References(s) for _ in s.drones]
    for k in range(6):
        step = (40 + k) * s.comm_every  # (the path turns here)
        kin = _exchanged(s, 20 + k)
        sent = np.array([alone[i].frame_heading(i, step) for i in range(len(s.drones))])
        assert np.array_equal(sent, together.frame_headings(step))
        _, mode, base = together.rows(step, s.comm_every, kin, mask)
        for i, refs in enumerate(alone):
            _, m, b = refs.row(i, step, s.comm_every, kin, mask, sent)
            assert m[0] == mode[i] and np.array_equal(b[0], base[i]), (k, i)
    f = together.graph.follower_index
    assert (mode[f] == REF_FREE_TURNING).all() or heard is not None  # (some hear nobody)


@pytest.mark.parametrize("waypoints", [None, ((0.0, 0.0, 5.0), (12.0, 0.0, 5.0),
                                              (12.0, -14.0, 7.0), (-6.0, -20.0, 5.0))],
                         ids=["v5_corners", "another_path"])
def test_followers_told_no_plan_turn_with_the_leader(waypoints):
    """With only the leader's heading (one exchange late, no acceleration of it), the
    followers keep the turning formation within twice the formation error of followers
    that know the plan."""
    s = turning(40.0, waypoints)
    told = simulate(s)
    shared = simulate(replace(s, formation=replace(s.formation, plan="shared")))

    def rms(r):
        off = world_offsets(s, np.arange(r.logs.state.shape[0]) * (s.log_every * s.dt_s))
        return float(np.sqrt(np.mean(formation_error(
            r.logs.state[..., 0:3], off, np.full(off.shape[0], s.leader_index)) ** 2)))
    assert rms(told) < 2.0 * rms(shared)
    assert rms(told) < 0.1 * float(np.abs(np.array([d.offset_m for d in s.drones])).max())
