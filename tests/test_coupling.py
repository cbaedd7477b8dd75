"""RK4 of swarm.model.dynamics against an independent DOP853 integration, on an ASYMMETRIC
vehicle, so that the gyroscopic and inertia-coupling terms are exercised.

The paper's vehicle has Ix = Iy = Iz, so the ``(Iy - Iz)``-style coupling terms vanish
in every other test, and the ``Ir`` gyroscopic term is tiny. Here Ix, Iy, Iz all differ,
Ir is large, and four rotors follow sinusoids of different frequencies around hover, so
the signed sum ``omega_sum = -w1 + w2 - w3 + w4`` changes sign and the angles reach
tens of degrees. The paper's equations (the module docstring of swarm.model.dynamics) are
written out again below, without importing the model's derivative, and integrated with
scipy's DOP853 at 1e-12 tolerances over each held-input step; the simulator's own RK4
at its 1 kHz step must stay within 1e-6 of that over 5 s, all 12 state components.
A second test shows the comparison is not vacuous: without the asymmetry, or without
Ir, the same inputs give angles that differ by far more than that tolerance.
"""

from __future__ import annotations

import dataclasses
import math
from functools import cache

import numpy as np
from scipy.integrate import solve_ivp

from swarm.model.dynamics import Vehicle, rk4_step

ASYMMETRIC = Vehicle(
    inertia_kg_m2=(1.0e-3, 1.6e-3, 2.5e-3),
    rotor_inertia_kg_m2=3.0e-5,  # large, so that the gyroscopic term matters
    drag=(0.01, 0.02, 0.03, 0.04, 0.05, 0.06),  # all different: a swapped K is caught
    quadratic_drag_area_m2=0.02,
)
DT_S, DURATION_S = 1e-3, 5.0  # the simulator's default tick
STEPS = round(DURATION_S / DT_S)
TOLERANCE = 1e-6
# Incommensurate frequencies and phases: every torque and omega_sum vary, none averages out.
SWING_RAD_S = 20.0
FREQUENCIES_RAD_S = 2 * math.pi * np.array([1.1, 1.7, 2.3, 2.9])
PHASES_RAD = np.array([0.0, 1.0, 2.0, 3.0])


def rotor_speeds(step: int) -> np.ndarray:
    """Rotor speeds held over step ``step`` (the same for both integrators)."""
    t = step * DT_S
    return ASYMMETRIC.hover_rotor_speed_rad_s + SWING_RAD_S * np.cos(
        FREQUENCIES_RAD_S * t + PHASES_RAD)


def paper_equations(_t: float, state: np.ndarray, w: np.ndarray, v: Vehicle) -> list:
    """dx/dt as printed in the paper (no wind, no external acceleration)."""
    m, arm, b, d = v.mass_kg, v.arm_m, v.thrust_coeff, v.yaw_coeff
    ix, iy, iz = v.inertia_kg_m2
    ir = v.rotor_inertia_kg_m2
    k1, k2, k3, k4, k5, k6 = v.drag
    w1, w2, w3, w4 = w
    u1 = b * (w1**2 + w2**2 + w3**2 + w4**2)
    u2 = arm * b * (w4**2 - w2**2)
    u3 = arm * b * (w3**2 - w1**2)
    u4 = d * (-(w1**2) + w2**2 - w3**2 + w4**2)
    omega_sum = -w1 + w2 - w3 + w4
    _, _, _, vx, vy, vz, th, ph, ps, dth, dph, dps = state
    # Quadratic drag -0.5 rho CdA |v| v / m, folded into one rate.
    quad = 0.5 * v.air_density_kg_m3 * v.quadratic_drag_area_m2 * math.hypot(vx, vy, vz) / m
    return [
        vx, vy, vz,
        u1 / m * (math.sin(th) * math.cos(ph) * math.cos(ps) + math.sin(ph) * math.sin(ps))
        - k4 / m * vx - quad * vx,
        u1 / m * (math.sin(th) * math.cos(ph) * math.sin(ps) - math.sin(ph) * math.cos(ps))
        - k5 / m * vy - quad * vy,
        u1 / m * math.cos(th) * math.cos(ph) - v.gravity_mps2 - k6 / m * vz - quad * vz,
        dth, dph, dps,
        (iy - iz) / ix * dph * dps + ir / ix * dph * omega_sum + u2 / ix - arm * k1 / ix * dth,
        (iz - ix) / iy * dth * dps - ir / iy * dth * omega_sum + u3 / iy - arm * k2 / iy * dph,
        (ix - iy) / iz * dph * dth + u4 / iz - arm * k3 / iz * dps,
    ]


@cache
def fly_rk4(vehicle: Vehicle) -> np.ndarray:
    """States ``(STEPS + 1, 12)`` from the model's RK4, starting at rest at the origin."""
    x = np.zeros(12)
    states = [x]
    for step in range(STEPS):
        x = rk4_step(x, rotor_speeds(step), vehicle, DT_S)
        states.append(x)
    return np.array(states)


def fly_reference(vehicle: Vehicle) -> np.ndarray:
    """The same flight with DOP853, restarted at every step because the input jumps."""
    x = np.zeros(12)
    states = [x]
    for step in range(STEPS):
        sol = solve_ivp(paper_equations, (step * DT_S, (step + 1) * DT_S), x,
                        method="DOP853", rtol=1e-12, atol=1e-12,
                        args=(rotor_speeds(step), vehicle))
        assert sol.success, sol.message
        x = sol.y[:, -1]
        states.append(x)
    return np.array(states)


def test_flight_exercises_the_coupling_terms():
    speeds = np.array([rotor_speeds(s) for s in range(STEPS)])
    omega_sum = speeds @ [-1.0, 1.0, -1.0, 1.0]
    assert omega_sum.min() < -10.0 and omega_sum.max() > 10.0  # varies and changes sign
    angles_deg = np.degrees(np.abs(fly_rk4(ASYMMETRIC)[:, 6:9]).max(axis=0))
    assert angles_deg[:2].min() > 20.0, angles_deg  # pitch and roll: tens of degrees


def test_coupling_terms_change_the_flight_by_far_more_than_the_tolerance():
    asymmetric = fly_rk4(ASYMMETRIC)[:, 6:9]
    symmetric = dataclasses.replace(ASYMMETRIC, inertia_kg_m2=(1.6e-3,) * 3)
    no_rotor_inertia = dataclasses.replace(ASYMMETRIC, rotor_inertia_kg_m2=0.0)
    for other in (symmetric, no_rotor_inertia):
        gap = np.abs(fly_rk4(other)[:, 6:9] - asymmetric).max()
        assert gap > 1e4 * TOLERANCE, (other, gap)


def test_rk4_matches_dop853_of_the_printed_equations():
    gap = np.abs(fly_rk4(ASYMMETRIC) - fly_reference(ASYMMETRIC))
    worst = float(gap.max())
    step, component = np.unravel_index(gap.argmax(), gap.shape)
    assert worst < TOLERANCE, (
        f"|RK4 - DOP853| = {worst:.3g} at t = {step * DT_S:.3f} s, x[{component}]")
