"""Closed-form checks of the quadrotor model, the mixer and the integrator."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from swarm.model.dynamics import Vehicle, allocate, derivatives, mix, rk4_step

V = Vehicle()
P = V.packed


def hover_state(z: float = 5.0) -> np.ndarray:
    x = np.zeros(12)
    x[2] = z
    return x


def test_hover_rotor_speed_balances_gravity():
    w = V.hover_rotor_speed_rad_s
    assert math.isclose(4 * V.thrust_coeff * w**2, V.mass_kg * V.gravity_mps2)
    dx = derivatives(hover_state(), np.full(4, w), V)
    np.testing.assert_allclose(dx, 0.0, atol=1e-12)


def test_hover_stays_put_for_a_second():
    x = hover_state()
    w = np.full(4, V.hover_rotor_speed_rad_s)
    for _ in range(1000):
        x = rk4_step(x, w, V, 1e-3)
    np.testing.assert_allclose(x, hover_state(), atol=1e-10)


def test_free_fall_with_linear_drag_matches_closed_form():
    # z'' = -g - (K6/m) z'  =>  z(t) = z0 - (g/k) t + (g/k^2)(1 - exp(-k t)), k = K6/m
    k, g, z0 = V.drag[5] / V.mass_kg, V.gravity_mps2, 100.0
    x = hover_state(z0)
    dt, n = 1e-3, 2000
    for _ in range(n):
        x = rk4_step(x, np.zeros(4), V, dt)
    t = n * dt
    z = z0 - g / k * t + g / k**2 * (1 - math.exp(-k * t))
    assert abs(x[2] - z) < 1e-9
    assert abs(x[5] - (-g / k) * (1 - math.exp(-k * t))) < 1e-9


def test_gyroscopic_and_coupling_terms_as_printed():
    x = hover_state()
    x[9], x[10], x[11] = 0.3, -0.7, 1.1  # theta', phi', psi'
    w = np.array([100.0, 120.0, 90.0, 130.0])
    wsum = -w[0] + w[1] - w[2] + w[3]
    u = mix(w, V)
    ix, iy, iz = V.inertia_kg_m2
    ir, arm, k = V.rotor_inertia_kg_m2, V.arm_m, V.drag
    dx = derivatives(x, w, V)
    assert math.isclose(dx[9], (iy - iz) / ix * x[10] * x[11] + ir / ix * x[10] * wsum
                        + u[1] / ix - arm * k[0] / ix * x[9])
    assert math.isclose(dx[10], (iz - ix) / iy * x[9] * x[11] - ir / iy * x[9] * wsum
                        + u[2] / iy - arm * k[1] / iy * x[10])


def test_mixer_matches_the_paper():
    w = np.array([1.0, 2.0, 3.0, 4.0]) * 50
    s = w**2
    u = mix(w, V)
    b, d, arm = V.thrust_coeff, V.yaw_coeff, V.arm_m
    np.testing.assert_allclose(u, [b * s.sum(), arm * b * (s[3] - s[1]),
                                   arm * b * (s[2] - s[0]), d * (-s[0] + s[1] - s[2] + s[3])])


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(0.0, V.rotor_speed_max_rad_s), min_size=4, max_size=4))
def test_allocation_inverts_the_mixer_within_limits(speeds):
    w = np.array(speeds)
    back, flags = allocate(mix(w, V), V)
    assert flags == 0
    # Compare squared speeds (what the mixer is linear in): sqrt magnifies round-off near 0.
    np.testing.assert_allclose(back**2, w**2, atol=1e-9 * V.rotor_speed_max_rad_s**2)


@settings(max_examples=200, deadline=None)
@given(st.floats(0.0, 3.0), st.floats(-1.0, 1.0), st.floats(-1.0, 1.0), st.floats(-0.1, 0.1))
def test_allocation_respects_limits_and_keeps_roll_and_pitch_first(u1, u2, u3, u4):
    w, flags = allocate(np.array([u1, u2, u3, u4]), V)
    assert np.all(w >= 0) and np.all(w <= V.rotor_speed_max_rad_s + 1e-9)
    got = mix(w, V)
    s_max = V.rotor_speed_max_rad_s**2
    lb = V.arm_m * V.thrust_coeff
    span = max(abs(u2), abs(u3)) / lb  # the widest opposite pair's spread of squares
    if span <= s_max * (1 - 1e-9):  # the torques fit the rotors' range: delivered exactly
        np.testing.assert_allclose(got[1:3], [u2, u3], atol=1e-9)
        assert flags & 2 == 0
    if flags & 2:  # scaled down together: same direction, smaller size
        assert np.hypot(*got[1:3]) <= np.hypot(u2, u3) + 1e-12
        assert got[1] * u2 >= -1e-15 and got[2] * u3 >= -1e-15
    if flags & 1 == 0:  # the thrust untouched: delivered exactly
        assert math.isclose(got[0], u1, rel_tol=1e-9, abs_tol=1e-9)
    else:  # it gave way only where the roll/pitch torques did not fit around it
        base = min(max(u1 / V.thrust_coeff / 4, 0.0), s_max)
        spread = np.array([-u3, -u2, u3, u2]) / lb / 2
        assert u1 < 0 or u1 > V.max_thrust_n or not (
            (base + spread >= -1e-12 * s_max).all()  # (the kernel's round-off allowance)
            and (base + spread <= s_max * (1 + 1e-12)).all())


def test_a_saturating_climb_keeps_the_roll_and_pitch_it_asks_for():
    # Twice the rotors' thrust, and a roll torque: thrust-first allocation would give
    # every rotor its maximum and no torque; roll/pitch first gives the torque exactly
    # and the most thrust that leaves room for it.
    u = np.array([2.0 * V.max_thrust_n, 0.0, 0.02, 0.0])
    w, flags = allocate(u, V)
    got = mix(w, V)
    assert flags & 1 and not flags & 2
    np.testing.assert_allclose(got[1:3], u[1:3], atol=1e-12)
    assert got[0] < V.max_thrust_n and np.isclose(w.max(), V.rotor_speed_max_rad_s)


def test_batch_of_n_equals_n_single_calls():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(2, 5, 12))
    w = rng.uniform(100, 250, size=(2, 5, 4))
    wind = rng.normal(size=(2, 5, 3))
    batch = rk4_step(x, w, V, 1e-3, wind=wind)
    assert batch.shape == x.shape
    for i in range(2):
        for j in range(5):
            one = rk4_step(x[i, j], w[i, j], V, 1e-3, wind=wind[i, j])
            np.testing.assert_array_equal(batch[i, j], one)


def test_wind_enters_as_drag_on_air_relative_velocity():
    x = hover_state()
    w = np.full(4, V.hover_rotor_speed_rad_s)
    wind = np.array([3.0, -2.0, 0.5])
    dx = derivatives(x, w, V, wind=wind)
    np.testing.assert_allclose(dx[3:6], np.array(V.drag[3:6]) / V.mass_kg * wind, atol=1e-12)
    quad = Vehicle(quadratic_drag_area_m2=0.02)
    dq = derivatives(x, w, quad, wind=wind)
    extra = 0.5 * quad.air_density_kg_m3 * 0.02 * np.linalg.norm(wind) * wind / quad.mass_kg
    np.testing.assert_allclose(dq[3:6] - dx[3:6], extra, atol=1e-12)


def test_the_readmes_rotor_figures():
    # README, "Rotor limits": hover needs 180.8 rad/s per rotor, and w_max = 260 rad/s
    # gives a thrust-to-weight of 2.07 (printed to those digits).
    v = Vehicle()
    assert round(v.hover_rotor_speed_rad_s, 1) == 180.8
    assert v.rotor_speed_max_rad_s == 260.0
    assert round(v.max_thrust_n / v.hover_thrust_n, 2) == 2.07
