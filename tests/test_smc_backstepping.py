"""Sliding mode and backstepping inner loops: Lyapunov decrease, reaching condition,
hover and the paper's step.

Until the cascade dispatches these kinds, the tests drive the pieces themselves with
:func:`fly`: the cascade's own outer loop (``cascade_kernel`` run for the PD kind on a
scratch state, only for the target it writes), the kind's inner kernel, the
allocation, the mixer and the model's RK4 step, as the engine's loop does
(:func:`test_the_harness_flies_the_engines_loop` checks it against ``simulate`` for
the PD kind). The ``simulate``-based tests run once ``"smc"`` and ``"backstepping"`` are
built-in kinds.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest

from swarm.control import backstepping as bs
from swarm.control import cascade, kinds, layout, smc
from swarm.control.cascade import cascade_kernel
from swarm.control.config import ControllerConfig, initial_controller_state
from swarm.control.layout import T_THETA, T_Z, TARGET
from swarm.model.dynamics import P_IX, Vehicle, allocate_kernel, mix_kernel, rk4_kernel
from swarm.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
DT = 1e-3  # [s], the scenarios' sample time
VEHICLE = Vehicle()  # the paper's parameters (those of scenarios/paper_step.toml)


@dataclass(frozen=True)
class KindUnderTest:
    name: str
    inner: Callable
    pack: Callable
    init: Callable
    gains: object


SMC = KindUnderTest("smc", smc.smc_inner, smc.pack_smc, smc.init_smc, smc.SmcGains())
BS = KindUnderTest("backstepping", bs.backstepping_inner, bs.pack_backstepping,
                   bs.init_backstepping, bs.BacksteppingGains())


def packed(kind: KindUnderTest, gains: object | None = None) -> np.ndarray:
    """The PD kind's packed gains (the outer loop's), with ``kind``'s region written."""
    g = ControllerConfig(kind="pd").packed(VEHICLE, DT)
    kind.pack(kind.gains if gains is None else gains, VEHICLE, DT, g)
    return g


@dataclass
class Flight:
    x: np.ndarray  # (n + 1, 12) states at the samples
    c: np.ndarray  # (n, N_CSTATE) controller state after each sample's law
    flags: np.ndarray  # (n,) the allocation's saturation bits


def fly(inner: Callable, g: np.ndarray, x0: np.ndarray, duration_s: float,
        ref: np.ndarray | None = None, target: np.ndarray | None = None,
        init: Callable | None = None, torque_n_m: float = 0.0,
        accel_z: float = 0.0, dt: float = DT) -> Flight:
    """Fly one drone with ``inner`` as its inner loops: the outer loop's target from
    ``ref (N_REF,)``, or a fixed ``target (TARGET,)``. ``torque_n_m`` is added to the
    pitch torque the law asks for (an external torque), ``accel_z`` [m/s^2] to the
    vertical acceleration (the model's direct external acceleration); ``dt`` [s] is the
    sample time (the law's and the RK4 step's)."""
    p = VEHICLE.packed
    x = np.array(x0, dtype=np.float64)
    c = initial_controller_state(x)
    if init is not None:
        init(x, g, c)
    scratch = c.copy()  # the cascade's outer loop writes PD's state: keep it apart
    ref = np.zeros(layout.N_REF) if ref is None else ref
    tgt = np.empty(TARGET) if target is None else np.array(target, dtype=np.float64)
    w, u, d = np.empty(4), np.empty(4), np.empty(4)
    work, wind, accel = np.empty((5, 12)), np.zeros(3), np.array([0.0, 0.0, accel_z])
    n = round(duration_s / dt)
    xs, cs, flags = np.empty((n + 1, 12)), np.empty((n, layout.N_CSTATE)), np.empty(n, int)
    xs[0] = x
    for j in range(n):
        if target is None:
            cascade_kernel(x, ref, scratch, g, p, dt, w, u, d, tgt)
        u1, u2, u3, u4 = inner(x, ref, tgt, c, g, p, dt, d)
        flags[j] = allocate_kernel(u1, u2 + torque_n_m, u3, u4, p, w)
        c[layout.S_WSUM] = mix_kernel(w, p)[4]
        cs[j] = c
        rk4_kernel(x, w, p, wind, accel, dt, work)
        xs[j + 1] = x
    return Flight(xs, cs, flags)


def at_rest(position: tuple[float, float, float], **angles: float) -> np.ndarray:
    x = np.zeros(12)
    x[:3] = position
    for i, name in ((6, "theta"), (7, "phi"), (8, "psi")):
        x[i] = angles.get(name, 0.0)
    return x


def hold(z: float) -> np.ndarray:
    """A fixed target: altitude ``z`` [m], level, yaw 0."""
    t = np.zeros(TARGET)
    t[T_Z] = z
    return t


# ------------------------------------------------------------------------ contracts


@pytest.mark.parametrize(("lo_g", "hi_g", "lo_s", "hi_s"), [
    (smc.G_SMC_Z, smc.G_SMC_END, smc.S_SMC_S, smc.S_SMC_END),
    (bs.G_BS_Z, bs.G_BS_END, bs.S_BS_Z1, bs.S_BS_END)])
def test_slots_lie_in_the_free_regions(lo_g, hi_g, lo_s, hi_s):
    assert layout.G_X <= lo_g < hi_g <= layout.N_GAINS
    assert layout.S_X <= lo_s < hi_s <= layout.N_CSTATE


def test_pack_writes_only_its_region():
    for kind, lo, hi in ((SMC, smc.G_SMC_Z, smc.G_SMC_END), (BS, bs.G_BS_Z, bs.G_BS_END)):
        before = ControllerConfig(kind="pd").packed(VEHICLE, DT)
        after = packed(kind)
        changed = np.flatnonzero(before != after)
        assert changed.size > 0 and changed.min() >= lo and changed.max() < hi


def test_smc_pack_puts_each_group_in_its_slots():
    gains = smc.SmcGains(lambda_z=1.5, k_z=2.5, layer_z=0.25, eta_z=0.5, lambda_tilt=11.0,
                         k_tilt=12.0, layer_tilt=13.0, eta_tilt=14.0, lambda_psi=5.0,
                         k_psi=6.0, layer_psi=7.0, eta_psi=8.0)
    g = packed(SMC, gains)
    assert g[smc.G_SMC_Z + smc.O_LAMBDA] == 1.5 and g[smc.G_SMC_Z + smc.O_LAYER] == 0.25
    assert g[smc.G_SMC_TILT + smc.O_K] == 12.0 and g[smc.G_SMC_PSI + smc.O_ETA] == 8.0


def test_backstepping_pack_puts_each_group_in_its_slots():
    gains = bs.BacksteppingGains(c1_z=1.0, c2_z=2.0, c1_tilt=3.0, c2_tilt=4.0, c1_psi=5.0,
                                 c2_psi=6.0)
    g = packed(BS, gains)
    assert [g[bs.G_BS_Z + bs.O_C1], g[bs.G_BS_Z + bs.O_C2], g[bs.G_BS_TILT + bs.O_C1],
            g[bs.G_BS_TILT + bs.O_C2], g[bs.G_BS_PSI + bs.O_C1],
            g[bs.G_BS_PSI + bs.O_C2]] == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]


@pytest.mark.parametrize(("cls", "field", "value", "match"), [
    (smc.SmcGains, "lambda_tilt", 0.0, r"^lambda_tilt: \S+ is outside \["),
    (smc.SmcGains, "k_z", -1.0, r"^k_z: \S+ is outside \["),
    (smc.SmcGains, "layer_psi", 0.0, r"^layer_psi: \S+ is outside \["),
    (smc.SmcGains, "eta_z", -0.1, r"^eta_z: \S+ is outside \["),
    (smc.SmcGains, "k_tilt", 1e9, r"^k_tilt: .*outside"),
    (smc.SmcGains, "eta_psi", math.nan, r"^eta_psi: \S+ is outside \["),
    (bs.BacksteppingGains, "c1_z", 0.0, r"^c1_z: \S+ is outside \["),
    (bs.BacksteppingGains, "c2_psi", -3.0, r"^c2_psi: \S+ is outside \["),
    (bs.BacksteppingGains, "c1_tilt", 1e6, r"^c1_tilt: .*outside"),
])
def test_bad_gains_are_refused_by_name(cls, field, value, match):
    with pytest.raises(ValueError, match=match):
        cls(**{field: value})


def test_gains_too_fast_for_the_sample_time_are_refused():
    with pytest.raises(ValueError, match=r"^layer_tilt: .* must be < 1/dt = 1000"):
        smc.pack_smc(smc.SmcGains(layer_tilt=0.04), VEHICLE, DT, np.zeros(layout.N_GAINS))
    with pytest.raises(ValueError, match=r"^c2_z: .* must be < 1/dt = 100 "):
        bs.pack_backstepping(bs.BacksteppingGains(c1_z=120.0, c2_z=120.0), VEHICLE, 0.01,
                             np.zeros(layout.N_GAINS))
    # s^2 + 2 c s + 1 + c^2 has the roots -c +- j.
    assert bs.fastest_pole(3.0, 3.0) == pytest.approx(math.hypot(3.0, 1.0))


@pytest.mark.parametrize("kind", [SMC, BS], ids=lambda k: k.name)
def test_inner_kernel_writes_what_the_cascade_reads(kind):
    """At hover the thrust is m g and the torques are zero; the vertical acceleration
    commanded is written; no observer (NaN); the diagnostics start NaN."""
    x = at_rest((0.0, 0.0, 5.0))
    c = initial_controller_state(x)
    kind.init(x, packed(kind), c)
    lo = smc.S_SMC_S if kind is SMC else bs.S_BS_Z1
    hi = smc.S_SMC_END if kind is SMC else bs.S_BS_END
    assert np.all(np.isnan(c[lo:hi]))
    c[layout.S_ACC + 2] = math.nan
    d = np.zeros(4)
    u = kind.inner(x, np.zeros(layout.N_REF), hold(5.0), c, packed(kind), VEHICLE.packed,
                   DT, d)
    assert u == pytest.approx((VEHICLE.hover_thrust_n, 0.0, 0.0, 0.0), abs=1e-12)
    assert c[layout.S_ACC + 2] == 0.0
    assert np.all(np.isnan(d))
    assert np.all(c[lo:hi] == 0.0)


def test_the_harness_flies_the_engines_loop():
    """fly() with the PD inner loops reproduces simulate() for the PD kind exactly."""
    from swarm.engine.sim import simulate

    s = load_scenario(ROOT / "scenarios" / "paper_step.toml")
    s = replace(s, duration_s=1.0, disturbance=replace(s.disturbance, enabled=False))
    assert s.vehicle == VEHICLE and s.dt_s == DT
    run = simulate(s, kind="pd")
    g = replace(s.controller, kind="pd").packed(s.vehicle, s.dt_s)
    f = fly(cascade._pd_inner, g, at_rest((2.0, 1.0, 0.0)), 1.0, ref=paper_reference())
    np.testing.assert_array_equal(f.x[:-1], run.logs.state[:, 0])


# --------------------------------------------------------------- backstepping: Lyapunov


@pytest.mark.parametrize(("channel", "x0", "target"), [
    ("altitude", at_rest((0.0, 0.0, 4.5)), hold(5.0)),
    ("pitch", at_rest((0.0, 0.0, 5.0), theta=0.2), hold(5.0)),
])
def test_backstepping_lyapunov_function_decreases_at_its_rate(channel, x0, target):
    """Nominal model: V = z1^2/2 + z2^2/2 of one channel obeys V' = -c1 z1^2 - c2 z2^2.

    Checked in integral form, ``V(t) - V(0) = -int_0^t (c1 z1^2 + c2 z2^2)`` (trapezoid
    on the samples), at every sample of 1 s. The law is continuous-time and its input
    held over a sample, so the identity holds up to a first-order discretisation error:
    to ``max(c1, c2) dt V(0)`` (measured: 0.73 of that at dt = 1 ms and at 0.1 ms), and
    ten times smaller at a ten times shorter sample. V falls at every sample.
    """
    col, grp, ch = {"altitude": (2, bs.G_BS_Z, 0), "pitch": (6, bs.G_BS_TILT, 1)}[channel]
    g = packed(BS)
    c1, c2 = g[grp + bs.O_C1], g[grp + bs.O_C2]
    r = target[T_Z] if channel == "altitude" else target[T_THETA]
    worst = {}
    for dt in (DT, DT / 10):
        f = fly(bs.backstepping_inner, g, x0, 1.0, target=target, dt=dt)
        assert np.all(f.flags == 0)  # the law is applied as computed
        z1 = r - f.x[:, col]
        z2 = -f.x[:, col + 3] + c1 * z1
        # The kernel's own z1, z2 (written at each sample) are these.
        np.testing.assert_allclose(f.c[:, bs.S_BS_Z1 + ch], z1[:-1], atol=1e-12)
        np.testing.assert_allclose(f.c[:, bs.S_BS_Z2 + ch], z2[:-1], atol=1e-12)
        v = 0.5 * (z1**2 + z2**2)
        rate = c1 * z1**2 + c2 * z2**2
        integral = np.concatenate([[0.0], np.cumsum(0.5 * dt * (rate[1:] + rate[:-1]))])
        worst[dt] = np.max(np.abs((v - v[0]) + integral))
        assert worst[dt] < max(c1, c2) * dt * v[0]
        assert np.all(np.diff(v) < 0)
        assert v[-1] < 1e-2 * v[0]
    assert worst[DT / 10] < worst[DT] / 8  # first order in dt: it is the sampling


def test_backstepping_leaves_the_closed_form_error_under_a_constant_disturbance():
    """With d = const on altitude, z1 settles at -d / (1 + c1 c2) (no integral action)."""
    d = -0.8  # [m/s^2], a constant external vertical acceleration
    g = packed(BS)
    c1, c2 = g[bs.G_BS_Z + bs.O_C1], g[bs.G_BS_Z + bs.O_C2]
    f = fly(bs.backstepping_inner, g, at_rest((0.0, 0.0, 5.0)), 6.0, target=hold(5.0),
            accel_z=d)
    assert 5.0 - f.x[-1, 2] == pytest.approx(-d / (1.0 + c1 * c2), rel=1e-3)


# ---------------------------------------------------------------- SMC: reaching condition


@pytest.mark.parametrize("eta", [0.0, None], ids=["eta=0", "eta=default"])
@pytest.mark.parametrize("channel", ["altitude", "pitch"])
def test_smc_reaching_condition_under_a_bounded_disturbance(channel, eta):
    """Constant |d| < k opposing the reaching: while |s| > phi_b, s s' <= -(k - |d|)|s|
    (s' by finite difference over a sample, to 0.1 % of (k - |d|) for the sampling); |s|
    enters the layer within |s0| / (k - |d|) (+ one sample) and stays (to 1e-9); for
    eta = 0 the reaching time is the closed form (|s0| - phi_b) / (k - |d|) to 1 %;
    inside the layer s settles at -d / (k/phi_b + eta) (to 0.1 %)."""
    gains = smc.SmcGains() if eta is None else smc.SmcGains(eta_z=eta, eta_tilt=eta)
    g = packed(SMC, gains)
    if channel == "altitude":  # e = 0.5 m, s0 > 0: a d < 0 opposes
        grp, col, ch = smc.G_SMC_Z, 2, 0
        k = g[grp + smc.O_K]
        d = -0.6 * k  # [m/s^2]
        x0, target, duration = at_rest((0.0, 0.0, 4.5)), hold(5.0), 6.0
        f = fly(smc.smc_inner, g, x0, duration, target=target, init=smc.init_smc,
                accel_z=d)
        r = target[T_Z]
    else:  # e = -0.3 rad, s0 = -0.3 lambda_tilt < 0: a d > 0 opposes
        grp, col, ch = smc.G_SMC_TILT, 6, 1
        k = g[grp + smc.O_K]
        d = 0.6 * k  # [rad/s^2], from an external pitch torque
        x0, target, duration = at_rest((0.0, 0.0, 5.0), theta=0.3), hold(5.0), 1.0
        f = fly(smc.smc_inner, g, x0, duration, target=target, init=smc.init_smc,
                torque_n_m=d * VEHICLE.packed[P_IX])
        r = target[T_THETA]
    assert np.all(f.flags == 0)  # the law (plus d) is applied as computed
    lam, layer, eta_ = g[grp + smc.O_LAMBDA], g[grp + smc.O_LAYER], g[grp + smc.O_ETA]
    s = -f.x[:, col + 3] + lam * (r - f.x[:, col])
    np.testing.assert_allclose(f.c[:, smc.S_SMC_S + ch], s[:-1], atol=1e-12)
    assert abs(s[0]) > layer
    outside = np.abs(s[:-1]) > layer
    ds = np.diff(s) / DT
    margin = k - abs(d)
    assert np.all((s[:-1] * ds)[outside] <= -(1.0 - 1e-3) * margin * np.abs(s[:-1])[outside])
    reach = np.flatnonzero(~outside)[0]
    assert reach * DT <= abs(s[0]) / margin + DT
    assert np.all(np.abs(s[reach:]) <= layer + 1e-9)
    if eta == 0.0:
        assert reach * DT == pytest.approx((abs(s[0]) - layer) / margin, rel=1e-2)
    assert s[-1] == pytest.approx(-d / (k / layer + eta_), rel=1e-3)


# ----------------------------------------------------------- hover and the paper's step


def paper_reference() -> np.ndarray:
    """The paper's step: hold (0, 0, 5) m, yaw pi/3 (scenarios/paper_step.toml)."""
    ref = np.zeros(layout.N_REF)
    ref[2], ref[9] = 5.0, math.pi / 3
    return ref


HOVER_TOL_M = 1e-6  # [m] a drone at rest at its reference stays there (the model is exact)
STEP_AT_S = 8.0  # [s]
STEP_TOL = {"z": 0.02, "xy": 0.02, "psi": 0.01}  # [m], [m], [rad] at STEP_AT_S


@pytest.mark.parametrize("kind", [SMC, BS], ids=lambda k: k.name)
def test_hover_is_held(kind):
    """At rest at (0, 0, 5) m for 5 s: within HOVER_TOL_M (the law cancels the model
    exactly). From a 0.2 rad roll at rest there: within 0.1 m throughout and 1 mm (and
    1e-4 rad) after 5 s (measured: peaks 0.031 m SMC, 0.037 m backstepping)."""
    ref = np.zeros(layout.N_REF)
    ref[2] = 5.0
    x0 = at_rest((0.0, 0.0, 5.0))
    f = fly(kind.inner, packed(kind), x0, 5.0, ref=ref, init=kind.init)
    assert np.max(np.abs(f.x[:, :3] - x0[:3])) < HOVER_TOL_M
    assert np.max(np.abs(f.x[:, 6:9])) < 1e-9
    assert np.all(f.flags == 0)
    f = fly(kind.inner, packed(kind), at_rest((0.0, 0.0, 5.0), phi=0.2), 5.0, ref=ref,
            init=kind.init)
    assert np.max(np.abs(f.x[:, :3] - x0[:3])) < 0.1
    assert np.max(np.abs(f.x[-1, :3] - x0[:3])) < 1e-3
    assert np.max(np.abs(f.x[-1, 6:9])) < 1e-4


@pytest.mark.parametrize("kind", [SMC, BS], ids=lambda k: k.name)
def test_the_paper_step_is_reached(kind):
    """From (2, 1, 0) at rest to (0, 0, 5) m, yaw pi/3, no d(t): within STEP_TOL by 8 s,
    and never below the ground nor 2 % above 5 m."""
    f = fly(kind.inner, packed(kind), at_rest((2.0, 1.0, 0.0)), STEP_AT_S,
            ref=paper_reference(), init=kind.init)
    assert_step_reached(f.x)


def assert_step_reached(x: np.ndarray) -> None:
    end = x[-1]
    assert abs(end[2] - 5.0) < STEP_TOL["z"]
    assert math.hypot(end[0], end[1]) < STEP_TOL["xy"]
    assert abs(end[8] - math.pi / 3) < STEP_TOL["psi"]
    assert x[:, 2].min() > -1e-9 and x[:, 2].max() < 5.1


# ------------------------------------------------------------ once the cascade dispatches


def _wired(name: str) -> bool:
    return name in kinds.BUILTIN


@pytest.fixture(scope="module")  # (overrides conftest.py's: the disturbance off)
def paper():
    s = load_scenario(ROOT / "scenarios" / "paper_step.toml")
    return replace(s, disturbance=replace(s.disturbance, enabled=False))


@pytest.mark.parametrize("name", [
    pytest.param(n, marks=pytest.mark.skipif(not _wired(n), reason=f"{n!r} is not wired"))
    for n in ("smc", "backstepping")])
def test_simulate_holds_hover(paper, name):
    from swarm.engine.sim import simulate

    s = replace(paper, duration_s=5.0,
                drones=(replace(paper.drones[0], initial_position_m=(0.0, 0.0, 5.0)),),
                trajectory=replace(paper.trajectory, yaw_rad=0.0))
    x = simulate(s, kind=name).logs.state[:, 0]
    assert np.max(np.abs(x[:, :3] - [0.0, 0.0, 5.0])) < HOVER_TOL_M
    assert np.all(np.isnan(simulate(s, kind=name).logs.disturbance_estimate))


@pytest.mark.parametrize("name", [
    pytest.param(n, marks=pytest.mark.skipif(not _wired(n), reason=f"{n!r} is not wired"))
    for n in ("smc", "backstepping")])
def test_simulate_reaches_the_paper_step(paper, name):
    from swarm.engine.sim import simulate

    run = simulate(replace(paper, duration_s=STEP_AT_S + DT), kind=name)
    assert not run.crashes
    assert_step_reached(run.logs.state[:, 0])


@pytest.mark.parametrize("name", [
    pytest.param(n, marks=pytest.mark.skipif(not _wired(n), reason=f"{n!r} is not wired"))
    for n in ("smc", "backstepping")])
def test_simulate_equals_the_harness(paper, name):
    """Once wired, the engine flies what fly() flies (the default gains)."""
    from swarm.engine.sim import simulate

    kind = SMC if name == "smc" else BS
    run = simulate(replace(paper, duration_s=1.0), kind=name)
    f = fly(kind.inner, packed(kind), at_rest((2.0, 1.0, 0.0)), 1.0, ref=paper_reference(),
            init=kind.init)
    np.testing.assert_array_equal(f.x[:-1], run.logs.state[:, 0])
