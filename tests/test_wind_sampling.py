"""The air velocity a drone feels is sampled at ``wind.sample_hz`` and held between
samples: what is held (the field where the drone will be at the middle of the hold), that
the hold survives any split of a run into advances, that it costs no accuracy worth the
name, and the errors for a rate that cannot be held."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from swarm.engine.sim import DroneSet, simulate
from swarm.formation.references import References
from swarm.model.wind import WindField
from swarm.scenario import load_scenario

# Not a shipped scenario: four drones on a circle in severe turbulence, a sheared mean
# wind from an odd direction and a gust front, with quadratic drag so that the wind
# pushes hard.
WINDY = """
name = "windy_circle"
duration_s = {duration}
comm_hz = 40.0
log_hz = 1000.0
seed = {seed}

[vehicle]
quadratic_drag_area_m2 = 0.02

[trajectory]
kind = "circle"
position_m = [0.0, 0.0, 4.0]
radius_m = 6.0
period_s = 14.0

[wind]
mean_speed_mps = 4.0
direction_deg = 213.0
shear = "power"
turbulence = "dryden"
w20_mps = 12.0
turbulence_altitude_m = 4.0
sample_hz = {sample_hz}

[[wind.gusts]]
start_s = 1.5
origin_m = [-30.0, 0.0, 0.0]
amplitude_mps = 5.0
half_length_m = 6.0

[formation]
leader = 0
edges = [[1, 0], [2, 0], [3, 1], [3, 2]]

[[drone]]
id = 0
initial_position_m = [6.0, 0.0, 0.0]

[[drone]]
id = 1
initial_position_m = [4.0, 1.5, 0.0]
offset_m = [-2.0, 1.5, 0.0]

[[drone]]
id = 2
initial_position_m = [4.0, -1.5, 0.0]
offset_m = [-2.0, -1.5, 0.0]

[[drone]]
id = 3
initial_position_m = [2.0, 0.0, 0.0]
offset_m = [-4.0, 0.0, 0.0]
"""


def _windy(tmp_path: Path, sample_hz: float, duration: float = 6.0, seed: int = 9031):
    path = tmp_path / f"windy_{sample_hz:g}_{seed}.toml"
    path.write_text(WINDY.format(duration=duration, seed=seed, sample_hz=sample_hz))
    return load_scenario(path)


def test_each_hold_is_the_field_at_the_drone_at_its_middle(tmp_path: Path) -> None:
    s = _windy(tmp_path, 100.0, duration=2.0)
    every, dt = s.wind_every, s.dt_s
    assert every == 10
    lg = simulate(s).logs  # logged every tick: the state at a tick's start, its wind
    field = WindField(s.wind, s.seed)
    h = 0.5 * (every - 1) * dt
    for k in range(0, lg.t.size - every, every):
        held = lg.wind[k:k + every]
        assert np.array_equal(held, np.broadcast_to(held[0], held.shape))
        x = lg.state[k]
        at = x[:, 0:3] + h * x[:, 3:6]  # where each drone will be, at its velocity now
        expect = field.velocity(lg.t[k] + h, at)
        np.testing.assert_allclose(held[0], expect, rtol=0, atol=1e-12)
    assert np.abs(lg.wind).max() > 3.0  # it blows


def test_sampling_every_tick_is_the_field_at_each_ticks_start(tmp_path: Path) -> None:
    s = _windy(tmp_path, 1000.0, duration=1.0)
    assert s.wind_every == 1
    lg = simulate(s).logs
    field = WindField(s.wind, s.seed)
    for k in range(0, lg.t.size, 37):
        np.testing.assert_allclose(lg.wind[k], field.velocity(lg.t[k], lg.state[k, :, 0:3]),
                                   rtol=0, atol=1e-12)


def test_the_hold_survives_any_split_of_the_run_into_advances(tmp_path: Path) -> None:
    # 25-tick exchanges across 10-tick holds, and a set advanced 7 ticks at a time: the
    # held air lives in the set, not in one call.
    s = _windy(tmp_path, 100.0, duration=1.0)
    whole = simulate(s, coupling="decentralised")
    drones = DroneSet([s])
    refs = References(s, "decentralised")
    step = 0
    while step < s.steps:
        n = min(7, s.steps - step)
        traj, mode, base = refs.rows(step, n, drones.exchanged())
        drones.advance(traj[None], mode, base)
        step += n
    assert np.array_equal(drones.logs.state, whole.logs.state, equal_nan=True)
    assert np.array_equal(drones.logs.wind, whole.logs.wind)


@pytest.mark.parametrize("seed", [3, 4242])
def test_a_100_hz_hold_moves_a_drone_by_well_under_a_millimetre(tmp_path: Path,
                                                                 seed: int) -> None:
    # Measured: 0.04-0.05 mm here, 0.01-0.02 mm on the shipped windy scenarios
    # (triangle_wind, v5_corners, gust_only), against 0.6-1.1 mm on those for a hold
    # sampled at its start (a lag of half the hold). 0.2 mm leaves room for other draws
    # and still fails that lagging hold.
    every_tick = simulate(_windy(tmp_path, 1000.0, seed=seed))
    held = simulate(_windy(tmp_path, 100.0, seed=seed))
    moved = np.abs(held.logs.state[:, :, 0:3] - every_tick.logs.state[:, :, 0:3]).max()
    assert moved < 2e-4
    swing = np.abs(every_tick.logs.wind - every_tick.logs.wind.mean(axis=0)).max()
    assert swing > 2.0  # (a field that hardly moves would prove nothing)


def test_a_rate_that_cannot_be_held_is_an_error_naming_the_key(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"wind\.sample_hz: must divide the step rate"):
        _windy(tmp_path, 300.0)
    with pytest.raises(ValueError, match=r"wind\.sample_hz: .* faster than the step rate"):
        _windy(tmp_path, 2000.0)
    with pytest.raises(ValueError, match=r"sample_hz"):
        _windy(tmp_path, -5.0)


def test_a_calm_scenario_does_not_care_about_the_wind_rate(tmp_path: Path) -> None:
    s = load_scenario(Path(__file__).resolve().parent.parent / "scenarios" / "paper_step.toml")
    calm = replace(s, dt_s=0.004, comm_hz=50.0, log_hz=50.0, duration_s=1.0)
    assert not calm.wind.blows and DroneSet([calm]).wind_every.tolist() == [0]
