"""The in-process engine: the paper's step flies, batches equal single runs, a drone's
own reference row is its row of all, and a disturbance or plant for named drones hits
those alone."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from swarm.engine.sim import simulate, simulate_batch
from swarm.scenario import Detour, Leader, load_scenario

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize("kind", ["ladrc", "pd"])
def test_paper_step_reaches_its_targets_before_the_disturbance(paper, kind):
    s = replace(paper, duration_s=5.0)
    r = simulate(s, kind=kind)
    x = r.logs.state[-1, 0]
    assert abs(x[2] - 5.0) < 0.05  # z
    assert abs(x[8] - np.pi / 3) < 0.02  # psi
    assert np.hypot(x[0], x[1]) < 0.1  # x, y
    if kind == "ladrc":
        assert np.all(np.isnan(r.logs.disturbance_estimate)) is np.False_
    else:
        assert np.all(np.isnan(r.logs.disturbance_estimate))


def test_leso_estimates_the_injected_gravity_when_not_fed_forward(paper):
    ladrc = replace(paper.controller.ladrc, gravity_feedforward=False)
    s = replace(paper, duration_s=5.0, controller=replace(paper.controller, ladrc=ladrc))
    r = simulate(s, kind="ladrc")
    # At hover the altitude channel's total disturbance is -g (plus tiny drag).
    assert r.logs.disturbance_estimate[-1, 0, 0] == pytest.approx(-9.81, abs=0.02)


def test_batch_of_n_equals_n_single_runs(paper):
    base = replace(paper, duration_s=2.0)
    batch = [replace(base, vehicle=replace(base.vehicle, mass_kg=m)) for m in (0.18, 0.2, 0.23)]
    together = simulate_batch(batch)
    for s, r in zip(batch, together, strict=True):
        alone = simulate(s)
        np.testing.assert_array_equal(r.logs.state, alone.logs.state)
        np.testing.assert_array_equal(r.logs.rotor_speed, alone.logs.rotor_speed)


def test_saturation_is_counted(paper):
    r = simulate(replace(paper, duration_s=2.0))
    # The climb asks for more than the rotors give: the limit binds at the start.
    assert r.saturated_steps[0] > 0
    assert np.all(r.logs.rotor_speed <= paper.vehicle.rotor_speed_max_rad_s + 1e-9)


@pytest.mark.parametrize("detours", [(), (Detour(start_s=0.05, duration_s=0.3,
                                                    offset_m=(1.0, -2.0, 0.5), ramp_s=0.1),)],
                         ids=["plan", "detour"])
@pytest.mark.parametrize(("policy", "law", "frame"), [
    ("successor", "pva", "path"), ("hold", "pva", "world"), ("successor", "pv", "world"),
    ("hold", "pv", "path")])
def test_one_drones_reference_row_equals_its_row_of_all(policy, law, frame, detours):
    """What a drone process computes for itself is what the in-process engine does (the
    leader on its detour too, while it flies)."""
    from swarm.formation.references import References
    from swarm.scenario import Formation

    s = load_scenario(ROOT / "scenarios" / "v7_lemniscate.toml")
    s = replace(s, formation=replace(s.formation, leader_loss=policy, law=law, frame=frame),
                leader=Leader(detours=detours))
    assert isinstance(s.formation, Formation)
    rng = np.random.default_rng(7)
    every, mine = References(s), [References(s) for _ in s.drones]
    n = len(s.drones)
    for k in range(12):
        if k == 4:
            for r in (every, *mine):
                r.lose(5)  # a follower
        if k == 8:
            for r in (every, *mine):
                r.lose(s.leader_index)
        kin = rng.normal(size=(n, 9))  # positions, velocities, accelerations
        heard = rng.random(n) > 0.2
        kin[~heard] = np.nan  # what a drone has of those it did not hear
        traj, mode, base = every.rows(20 * k, 20, kin, heard)
        for i, r in enumerate(mine):
            t_i, m_i, b_i = r.row(i, 20 * k, 20, kin, heard)
            np.testing.assert_array_equal(t_i, traj)
            assert m_i.tolist() == [mode[i]]
            np.testing.assert_array_equal(b_i[0], base[i])  # the same sum, to the bit


# ------------------------------------------------- a disturbance or plant for some drones


@pytest.fixture(scope="module")
def triangle():
    """The triangle, 3 s."""
    return replace(load_scenario(ROOT / "scenarios" / "triangle_wind.toml"), duration_s=3.0)


def _states(s, coupling="decentralised"):
    logs = simulate(s, coupling=coupling).logs
    return {k: np.asarray(v) for k, v in vars(logs).items() if k != "t"}


def _equal(a, b, which):
    return all(np.array_equal(a[k][:, which], b[k][:, which], equal_nan=True) for k in a)


@pytest.mark.parametrize("table", ["disturbance", "plant"])
def test_a_disturbance_or_plant_for_the_leader_alone_hits_the_leader_alone(triangle, table):
    """Decentralised (nobody reads another): with ``drones = [leader]`` the followers fly
    what they fly without it, the leader what it flies when it hits every drone."""
    lead = triangle.leader_index
    followers = [i for i in range(len(triangle.drones)) if i != lead]
    if table == "disturbance":
        on = replace(triangle.disturbance, enabled=True, start_s=1.0, axis="y", scale=2.0)
        none = replace(triangle, disturbance=replace(on, enabled=False))
    else:
        on = replace(triangle.plant, payload_kg=0.1, payload_at_s=1.0, mass_scale=1.1)
        none = replace(triangle, plant=replace(on, payload_kg=0.0, mass_scale=1.0))
    every = replace(triangle, **{table: on})
    named = replace(triangle, **{table: replace(on, drones=(triangle.formation.leader,))})
    got, all_hit, nobody = _states(named), _states(every), _states(none)
    assert _equal(got, nobody, followers) and _equal(got, all_hit, [lead])
    # ... and it does hit the leader.
    assert np.abs(got["state"][:, lead, 0:3] - nobody["state"][:, lead, 0:3]).max() > 1e-3


def test_naming_every_drone_is_naming_none(triangle):
    ids = triangle.drone_ids
    on = replace(triangle.disturbance, enabled=True, start_s=1.0)
    a = _states(replace(triangle, disturbance=on), "consensus")
    b = _states(replace(triangle, disturbance=replace(on, drones=ids[::-1])), "consensus")
    assert _equal(a, b, slice(None))
