"""``formation.plan = "leader"``: followers that are not told the plan."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from swarm import cli
from swarm.messages import SetpointKind
from swarm.references import REF_FREE, References
from swarm.scenario import Formation, ScenarioError, load_scenario, parse_scenario
from swarm.sim import simulate
from swarm.steering import Setpoint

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


@pytest.mark.parametrize(("key", "value"), [("law", '"pv"'), ("frame", '"path"')])
def test_the_plan_of_the_leader_alone_takes_the_pva_law_in_the_world_frame(key, value):
    text = (ROOT / "scenarios" / "triangle_wind.toml").read_text().replace(
        "[formation]\n", f'[formation]\nplan = "leader"\n{key} = {value}\n')
    with pytest.raises(ScenarioError, match=r"formation\.plan: 'leader' flies the pva law"):
        parse_scenario(text, "t.toml")
    assert Formation(plan="leader").plan == "leader"
