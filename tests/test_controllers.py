"""The controller interface: kinds selected by controller.kind, a user's plain-Python
inner loops registered and flown by the same kernel as the built-in ones."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from swarm.control import kinds
from swarm.engine.sim import simulate
from swarm.scenario import ScenarioError, parse_scenario, scenario_to_toml

ROOT = Path(__file__).resolve().parent.parent
USER = ROOT / "docs" / "user_controller.py"

HOVER = """
name = "hover_user"
duration_s = 4.0
log_hz = 100.0
[controller]
kind = "{kind}"
[trajectory]
kind = "hover"
[[drone]]
id = 0
initial_position_m = [0.0, 0.0, 5.0]
"""


@pytest.fixture(scope="module")
def user_kind() -> str:
    kinds.load_module(str(USER))
    return "plain_pd"


def test_a_registered_kind_is_selectable_and_its_table_validated(user_kind: str) -> None:
    assert user_kind in kinds.names()
    s = parse_scenario(HOVER.format(kind=user_kind) + "[controller.plain_pd]\n"
                       "omega_attitude = 10.0\n", "u.toml")
    params = s.controller.params_of(user_kind)
    assert params.omega_attitude == 10.0 and params.omega_altitude == 3.0
    assert parse_scenario(scenario_to_toml(s)) == s  # the run directory's copy reads back
    with pytest.raises(ScenarioError, match=r"u\.toml: controller\.plain_pd\.gain: unknown key"):
        parse_scenario(HOVER.format(kind=user_kind) + "[controller.plain_pd]\ngain = 1\n",
                       "u.toml")


def test_an_unknown_kind_names_the_file_the_key_and_the_kinds() -> None:
    with pytest.raises(ScenarioError, match=r"u\.toml: controller\.kind: expected one of "
                                            r"'ladrc', 'pd'.*got 'nope'"):
        parse_scenario(HOVER.format(kind="nope"), "u.toml")


def test_a_registered_kind_holds_hover_through_the_engines_kernel(user_kind: str) -> None:
    s = parse_scenario(HOVER.format(kind=user_kind))
    r = simulate(s)
    z = r.logs.state[:, 0, 2]
    assert not r.crashes
    assert np.nanmax(np.abs(z - 5.0)) < 0.01  # it starts at its reference and stays
    assert np.nanmax(np.abs(r.logs.state[:, 0, 6:8])) < 1e-3  # level


def test_a_registered_kind_rejects_a_wrong_output_shape() -> None:
    class Broken:
        def __init__(self, params, vehicle, dt) -> None: ...

        def step(self, x, target):
            return np.zeros(3)

    kinds.register("broken_test_kind", Broken)
    s = parse_scenario(HOVER.format(kind="broken_test_kind"))
    with pytest.raises(ValueError, match="must return 4 inputs"):
        simulate(s)


def test_registering_a_built_in_name_is_refused() -> None:
    with pytest.raises(ValueError, match="must be a new identifier"):
        kinds.register("ladrc", object)


PLANT = HOVER.replace("duration_s = 4.0", "duration_s = 12.0") + """
[controller.pd]
kp = 15.0
kd = 15.0
derivative = "measurement"
[plant]
{plant}
"""


@pytest.mark.parametrize("plant", ["payload_kg = 0.1\npayload_at_s = 2.0", "mass_scale = 1.5"])
def test_a_heavier_plant_than_the_model_sags_pd_by_the_closed_form_and_not_ladrc(
        plant: str) -> None:
    """PD (no integral action) cancels the gravity of the mass it knows: with a true mass
    1.5 times that, it holds ``kp e = g (1.5 - 1)`` below its reference; LADRC's observer
    takes up the difference."""
    s = parse_scenario(PLANT.format(kind="pd", plant=plant))
    z = simulate(s).logs.state[:, 0, 2]
    sag = s.vehicle.gravity_mps2 * 0.5 / s.controller.pd.kp
    assert abs((5.0 - z[-1]) - sag) < 1e-3, (5.0 - z[-1], sag)
    z = simulate(parse_scenario(PLANT.format(kind="ladrc", plant=plant))).logs.state[:, 0, 2]
    assert abs(5.0 - z[-1]) < 1e-3


@pytest.mark.parametrize("kind", kinds.BUILTIN)
def test_every_built_in_kind_holds_hover_and_flies_the_papers_step(kind: str) -> None:
    """Hover: at rest at its reference, a drone stays within 1 cm and level. The step
    (scenarios/paper_step.toml, from (2, 1, 0) to (0, 0, 5)): within 5 cm of the target
    by t = 5 s, before the test signal starts."""
    hover = simulate(parse_scenario(HOVER.format(kind=kind)))
    assert np.nanmax(np.abs(hover.logs.state[:, 0, 2] - 5.0)) < 0.01, kind
    assert np.nanmax(np.abs(hover.logs.state[:, 0, 6:8])) < 1e-3, kind
    from swarm.scenario import load_scenario

    step = simulate(load_scenario(ROOT / "scenarios" / "paper_step.toml"), kind=kind)
    lg = step.logs
    at5 = np.searchsorted(lg.t, 5.0) - 1
    assert not step.crashes, kind
    assert np.linalg.norm(lg.state[at5, 0, 0:3] - [0.0, 0.0, 5.0]) < 0.05, kind


# ----------------------------------------------------------------------------- mpc


def _mpc(**kw):
    from swarm.control.mpc import Mpc, MpcGains
    from swarm.model.dynamics import Vehicle

    return Mpc(MpcGains(**kw), 30.0, Vehicle())


def test_mpc_commands_never_leave_the_acceleration_limit() -> None:
    from swarm.control.mpc import OCTAGON, acceleration_limit
    from swarm.model.dynamics import Vehicle

    mpc = _mpc()
    a_max = acceleration_limit(30.0, Vehicle()) * np.cos(np.pi / OCTAGON)
    rng = np.random.default_rng(3)
    for _ in range(200):  # far references and fast states push it against the limit
        x = np.zeros(12)
        x[0:2], x[3:5] = rng.normal(0, 5, 2), rng.normal(0, 3, 2)
        ref = np.zeros(10)
        ref[0:2], ref[3:5] = rng.normal(0, 20, 2), rng.normal(0, 2, 2)
        ref[6:8] = rng.normal(0, 4, 2)
        ax, ay = mpc.solve(x, ref)
        plan = mpc.plan  # the whole horizon
        for k in range(mpc.n):
            a = np.array([plan[k], plan[mpc.n + k]])
            for m in range(OCTAGON):
                side = np.array([np.cos(2 * np.pi * m / OCTAGON), np.sin(2 * np.pi * m / OCTAGON)])
                assert side @ a <= a_max + 1e-4
        assert np.hypot(ax, ay) <= a_max / np.cos(np.pi / OCTAGON) + 1e-4
    assert mpc.failures == 0
    assert mpc.stats()["solve_us"]["count"] == 200


def test_mpc_without_active_limits_is_the_least_squares_solution() -> None:
    """Away from the limits the QP is least squares: its first command matches the normal
    equations of the condensed cost to the solver's tolerance."""
    from swarm.control.mpc import prediction_matrices

    mpc = _mpc()
    g, n, h = mpc.gains, mpc.n, mpc.h
    x = np.zeros(12)
    x[0], x[3] = 0.3, -0.1
    ref = np.zeros(10)
    ref[0], ref[3], ref[6] = 0.5, 0.2, 0.05
    ax, _ = mpc.solve(x, ref)
    sp, sv = prediction_matrices(n, h)
    tau = h * np.arange(1, n + 1)
    d = np.eye(n) - np.eye(n, k=-1)
    lhs = g.q_position * sp.T @ sp + g.q_velocity * sv.T @ sv + g.r_accel * np.eye(n) \
        + g.r_delta * d.T @ d
    r = ref[0] + ref[3] * tau + 0.5 * ref[6] * tau ** 2
    rhs = (g.q_position * sp.T @ (r - x[0] - tau * x[3])
           + g.q_velocity * sv.T @ (ref[3] + ref[6] * tau - x[3]) + g.r_accel * ref[6])
    expected = np.linalg.solve(lhs, rhs)
    assert abs(ax - expected[0]) < 1e-3 * max(1.0, abs(expected[0]))


def test_mpc_rate_must_divide_the_physics_rate() -> None:
    with pytest.raises(ScenarioError, match=r"controller\.mpc\.rate_hz: 300 Hz must divide"):
        parse_scenario(HOVER.format(kind="mpc") + "[controller.mpc]\nrate_hz = 300.0\n")


def test_chattering_is_the_power_share_above_the_stated_frequency() -> None:
    """Two sines of amplitudes 1 and 2 on the torques, one under and one over
    CHATTER_HZ, each on a whole number of periods: the share above is 4 / (1 + 4)."""
    from swarm.analysis.compare_kinds import CHATTER_HZ, chattering

    t = np.arange(2000) / 200.0  # 10 s at 200 Hz
    slow, fast = np.sin(2 * np.pi * 2.0 * t), 2 * np.sin(2 * np.pi * (CHATTER_HZ + 5) * t)
    inputs = np.zeros((t.size, 1, 4))
    inputs[:, 0, 1] = inputs[:, 0, 2] = 3.0 + slow + fast  # (a mean is not power)
    assert abs(chattering(t, inputs, np.ones(t.size, bool)) - 0.8) < 1e-9
    coarse = t[::10]  # 20 Hz: too slow to see 10 Hz
    assert chattering(coarse, inputs[::10], np.ones(coarse.size, bool)) is None


@pytest.mark.parametrize("command", ["attitude", "rotors"])
def test_a_policys_command_bypasses_the_cascade(command: str) -> None:
    """CMD_ATTITUDE: thrust m g and level attitude targets hold a hovering drone where it
    is (its LADRC attitude loops keep it level); CMD_ROTORS: the hover rotor speed does,
    with no controller at all, and a speed beyond the limit is clipped and flagged."""
    from swarm.control.layout import CMD_ATTITUDE, CMD_ROTORS, G_COMMAND, S_CMD
    from swarm.engine.sim import DroneSet
    from swarm.formation.references import N_BASE, REF_HOLD
    from swarm.formation.trajectory import N_TRAJ

    s = parse_scenario(HOVER.format(kind="ladrc"))
    v = s.vehicle
    ds = DroneSet([s])
    if command == "attitude":
        ds.g[0, G_COMMAND] = CMD_ATTITUDE
        ds.c[0, S_CMD:S_CMD + 4] = [v.mass_kg * v.gravity_mps2, 0.0, 0.0, 0.0]
    else:
        ds.g[0, G_COMMAND] = CMD_ROTORS
        ds.c[0, S_CMD:S_CMD + 4] = v.hover_rotor_speed_rad_s
    base = np.zeros((1, N_BASE))
    base[0, 2] = 7.0  # a reference far away, which the command overrides
    ds.advance(np.zeros((1, 2000, N_TRAJ)), np.array([REF_HOLD]), base)
    assert np.abs(ds.x[0, 0:3] - [0.0, 0.0, 5.0]).max() < 1e-6
    assert ds.sat_steps[0] == 0
    if command == "rotors":
        ds.c[0, S_CMD] = 2 * v.rotor_speed_max_rad_s
        ds.advance(np.zeros((1, 10, N_TRAJ)), np.array([REF_HOLD]), base)
        assert ds.sat_steps[0] == 10
