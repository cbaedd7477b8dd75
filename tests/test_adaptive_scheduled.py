"""Adaptive and gain-scheduled LADRC: equal to LADRC when idle, b0 follows a payload,
the bandwidths switch without a bump."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import NamedTuple

import numpy as np
import pytest

from swarm.control import adaptive, layout, scheduled
from swarm.control.adaptive import AdaptiveGains, adaptive_inner, adaptive_update
from swarm.control.cascade import cascade_kernel
from swarm.control.config import ControllerConfig, initial_controller_state
from swarm.control.kinds import K_LADRC
from swarm.control.ladrc import LadrcGains, observer_gains
from swarm.control.layout import TARGET
from swarm.control.scheduled import ScheduleGains, scheduled_inner, scheduled_update
from swarm.model.dynamics import P_MASS, Vehicle, allocate_kernel, mix_kernel, rk4_kernel

DT = 1e-3
VEHICLE = Vehicle()
HOVER = np.array([0.0, 0.0, 5.0])


class Flight(NamedTuple):
    """One drone's logged flight: ``n`` samples."""

    x: np.ndarray  # states (n + 1, 12)
    u: np.ndarray  # applied inputs (n, 4) [N], [N m]
    c: np.ndarray  # controller states after each sample (n, N_CSTATE)


def refs_at(n: int, pos: np.ndarray, vel: np.ndarray | None = None,
            yaw: float = 0.0) -> np.ndarray:
    """References ``(n, N_REF)``: position ``pos (n, 3)`` or ``(3,)``, velocity likewise."""
    r = np.zeros((n, layout.N_REF))
    r[:, 0:3] = pos
    if vel is not None:
        r[:, 3:6] = vel
        r[:, 6:9] = np.gradient(np.broadcast_to(vel, (n, 3)), DT, axis=0)
    r[:, 9] = yaw
    return r


def fly(refs: np.ndarray, g: np.ndarray, kind: tuple[Callable, Callable, Callable] | None,
        mass_at: Callable[[float], float] | None = None) -> Flight:
    """Fly one drone from rest at ``refs[0]``'s position: the cascade's outer loop, then
    ``kind = (init, inner, update)`` (None: the cascade's own LADRC branch), the
    allocation, RK4. ``mass_at(t)`` is the plant's mass [kg] (the controller's stays)."""
    n = len(refs)
    x = np.zeros(12)
    x[0:3] = refs[0, 0:3]
    c = initial_controller_state(x)
    g_outer = g.copy()
    g_outer[layout.G_KIND] = K_LADRC
    if kind is not None:
        kind[0](x, g, c)
    p = VEHICLE.packed
    plant = p.copy()
    w, u, d, tgt = np.zeros(4), np.zeros(4), np.zeros(4), np.zeros(TARGET)
    work, zero3 = np.zeros((5, 12)), np.zeros(3)
    xs, us, cs = np.zeros((n + 1, 12)), np.zeros((n, 4)), np.zeros((n, layout.N_CSTATE))
    xs[0] = x
    for k in range(n):
        if kind is None:
            cascade_kernel(x, refs[k], c, g_outer, p, DT, w, u, d, tgt)
        else:  # the outer loop's target and acceleration from the cascade (scratch)
            scratch = c.copy()
            cascade_kernel(x, refs[k], scratch, g_outer, p, DT, w, u, d, tgt)
            c[layout.S_ACC : layout.S_ACC + 2] = scratch[layout.S_ACC : layout.S_ACC + 2]
            u1, u2, u3, u4 = kind[1](x, refs[k], tgt, c, g, p, DT, d)
            allocate_kernel(u1, u2, u3, u4, p, w)
            u[0], u[1], u[2], u[3], c[layout.S_WSUM] = mix_kernel(w, p)
            kind[2](x, c, g, p, u, DT)
        if mass_at is not None:
            plant[P_MASS] = mass_at(k * DT)
        rk4_kernel(x, w, plant, zero3, zero3, DT, work)
        xs[k + 1], us[k], cs[k] = x, u, c
    return Flight(xs, us, cs)


def adaptive_gains(gains: AdaptiveGains) -> np.ndarray:
    g = ControllerConfig().packed(VEHICLE, DT)
    adaptive.pack_adaptive(gains, VEHICLE, DT, g)
    return g


def scheduled_gains(gains: ScheduleGains) -> np.ndarray:
    g = ControllerConfig().packed(VEHICLE, DT)
    scheduled.pack_scheduled(gains, VEHICLE, DT, g)
    return g


ADAPTIVE = (adaptive.init_adaptive, adaptive_inner, adaptive_update)
SCHEDULED = (scheduled.init_scheduled, scheduled_inner, scheduled_update)


# ------------------------------------------------------------------------- layout


def test_slots_fit_the_free_regions():
    assert adaptive.A_END <= layout.N_GAINS and adaptive.S_END <= layout.N_CSTATE
    assert scheduled.H_END <= layout.N_GAINS and scheduled.S_END <= layout.N_CSTATE


# ----------------------------------------------------------------------- adaptive


def stepped_refs(n: int) -> np.ndarray:
    """At rest at HOVER, asked at once for a point (1, -0.7, 0.5) m off, yaw 0.3 rad."""
    r = refs_at(n, HOVER + np.array([1.0, -0.7, 0.5]), yaw=0.3)
    r[0, 0:3] = HOVER
    return r


@pytest.mark.parametrize(("kind", "g"), [
    (ADAPTIVE, lambda: adaptive_gains(AdaptiveGains(gamma_z=0.0, gamma_attitude=0.0))),
    (SCHEDULED, lambda: scheduled_gains(ScheduleGains(
        cruise_omega_c_scale=(1.0,) * 3, cruise_omega_o_scale=(1.0,) * 3,
        agile_omega_c_scale=(1.0,) * 3, agile_omega_o_scale=(1.0,) * 3))),
], ids=["adaptive-gamma-0", "scheduled-scales-1"])
def test_idle_variant_is_ladrc_bit_for_bit(kind, g):
    refs = stepped_refs(600)
    refs[:, 3] = np.linspace(0.0, 4.0, 600)  # (the speed crosses every mode's threshold)
    ladrc, variant = fly(refs, g(), None), fly(refs, g(), kind)
    assert np.abs(ladrc.u).max() > 0.0 and np.abs(ladrc.x[-1, 9:12]).max() > 0.1
    np.testing.assert_array_equal(variant.u, ladrc.u)
    np.testing.assert_array_equal(variant.x, ladrc.x)
    np.testing.assert_array_equal(variant.c[:, : layout.S_X], ladrc.c[:, : layout.S_X])


PAYLOAD_S, END_S = 10.0, 15.0  # the payload lands at 10 s; the flight ends at 15 s


def payload_flight(gamma_z: float) -> Flight:
    """Hover at HOVER; the plant's mass x 1.5 from PAYLOAD_S (b = cos/m drops by 1/1.5)."""
    m = VEHICLE.mass_kg
    return fly(refs_at(round(END_S / DT), HOVER), adaptive_gains(AdaptiveGains(gamma_z=gamma_z)),
               ADAPTIVE, mass_at=lambda t: m * (1.5 if t >= PAYLOAD_S else 1.0))


def altitude_error_after_payload(f: Flight) -> tuple[float, float]:
    """RMS and max of ``|z - z_r|`` [m] over PAYLOAD_S .. END_S."""
    e = f.x[round(PAYLOAD_S / DT) + 1 :, 2] - HOVER[2]
    return float(np.sqrt(np.mean(e**2))), float(np.abs(e).max())


def test_altitude_b0_follows_a_payload_and_stays_bounded():
    f = payload_flight(AdaptiveGains().gamma_z)
    nominal = 1.0 / VEHICLE.mass_kg
    b0 = f.c[:, adaptive.S_B0] / nominal  # b0 / nominal
    k10 = round(PAYLOAD_S / DT)
    # Before the payload: the model is right, b0 stays put (hover: no velocity, no drag).
    assert np.abs(b0[:k10] - 1.0).max() < 2e-3
    # After: toward b / b0_nominal = 1 / 1.5, within 2 % from 4 s on (tau = 1 / gamma = 1 s).
    assert np.abs(b0[k10 + 4000 :] * 1.5 - 1.0).max() < 0.02
    assert AdaptiveGains().b0_min_ratio <= b0.min() and b0.max() <= AdaptiveGains().b0_max_ratio
    # The attitude channels do not adapt by default.
    np.testing.assert_array_equal(f.c[:, adaptive.S_B0 + 1 : adaptive.S_B0 + 4],
                                  np.broadcast_to(1.0 / np.array(VEHICLE.inertia_kg_m2),
                                                  (len(f.c), 3)))


def test_altitude_error_after_payload_with_and_without_adaptation():
    fixed = altitude_error_after_payload(payload_flight(0.0))
    adapted = altitude_error_after_payload(payload_flight(AdaptiveGains().gamma_z))
    print(f"\naltitude error 10-15 s after a +50 % payload [m]: fixed b0 RMS {fixed[0]:.4f} "
          f"max {fixed[1]:.4f}; adaptive RMS {adapted[0]:.4f} max {adapted[1]:.4f}")
    # Both recover (LADRC rejects a gain error by itself); adaptation must not hurt much.
    assert fixed[1] < 0.5 and adapted[1] < 0.5
    assert adapted[0] <= 1.1 * fixed[0]


def test_attitude_b0_moves_toward_the_true_inertia_but_with_a_bias():
    # Nominal 1/Ix off by +30 % (pitch) and -20 % (roll); a 15 s weave keeps the torques
    # up. Coupling and drag torques correlated with u bias the estimate (why it is off
    # by default): within 10 % of 1/I, not within 1 %.
    ix = VEHICLE.inertia_kg_m2[0]
    ladrc = ControllerConfig().ladrc
    cfg = ControllerConfig(ladrc=dataclasses.replace(
        ladrc, theta=LadrcGains(30.0, 90.0, b0=1.3 / ix), phi=LadrcGains(30.0, 90.0, b0=0.8 / ix)))
    g = cfg.packed(VEHICLE, DT)
    adaptive.pack_adaptive(AdaptiveGains(gamma_attitude=2.0), VEHICLE, DT, g)
    n = 15000
    t = np.arange(n) * DT
    vel = np.stack([1.5 * np.sin(2 * np.pi * t / 2.0), 1.5 * np.cos(2 * np.pi * t / 2.5),
                    0 * t], axis=1)
    f = fly(refs_at(n, HOVER + np.cumsum(vel, axis=0) * DT, vel), g, ADAPTIVE)
    b0 = f.c[-1, adaptive.S_B0 + 1 : adaptive.S_B0 + 3] * ix
    print(f"\nattitude b0 / (1/I) after 15 s, from 1.3 and 0.8: {b0}")
    assert np.all(np.abs(b0 - 1.0) < 0.1)


def test_b0_is_clamped_to_its_bounds():
    # Bounds [0.8, 1.2] x nominal: the payload asks for 1/1.5 = 0.67, the bound holds it.
    g = adaptive_gains(AdaptiveGains(gamma_z=5.0, b0_min_ratio=0.8, b0_max_ratio=1.2))
    m = VEHICLE.mass_kg
    f = fly(refs_at(6000, HOVER), g, ADAPTIVE, mass_at=lambda t: m * (1.5 if t >= 1.0 else 1))
    b0 = f.c[:, adaptive.S_B0] * m
    assert b0.min() == pytest.approx(0.8, rel=1e-12) and b0.max() <= 1.2


def test_b0_is_frozen_without_gravity_feedforward():
    g = adaptive_gains(AdaptiveGains(gamma_z=5.0))
    g[adaptive.G_GFF] = 0.0
    f = fly(refs_at(2000, HOVER), g, ADAPTIVE)
    assert np.all(f.c[:, adaptive.S_B0] == g[adaptive.G_CH + 1])


@pytest.mark.parametrize(("field", "value"), [
    ("gamma_z", -1.0), ("b0_min_ratio", 1.5), ("b0_max_ratio", 0.5),
    ("min_input_fraction", 2.0)])
def test_adaptive_gains_refuse_values_out_of_range(field, value):
    with pytest.raises(ValueError, match=rf"^{field}: "):
        AdaptiveGains(**{field: value})


# ---------------------------------------------------------------------- scheduled


def test_observer_gains_kernel_is_ladrcs():
    for wo in (3.0, 10.0, 90.0, 135.0, 2000.0):
        assert scheduled.observer_gains_kernel(wo, DT) == pytest.approx(
            observer_gains(wo, DT), rel=1e-13)


def test_nominal_observer_bandwidth_is_read_back_from_the_packed_gains():
    g = scheduled_gains(ScheduleGains())
    wo = [ch.omega_o for ch in ControllerConfig().ladrc.channels()]
    assert g[scheduled.H_WO_NOM : scheduled.H_WO_NOM + 4] == pytest.approx(wo, rel=1e-12)


@pytest.mark.parametrize(("speed", "last", "expected"), [
    (0.0, "hover", "hover"), (0.6, "hover", "cruise"), (0.45, "cruise", "cruise"),
    (0.35, "cruise", "hover"), (3.0, "hover", "agile"), (2.95, "agile", "agile"),
    (0.1, "agile", "hover"), (1.0, "agile", "cruise")])
def test_mode_follows_the_reference_speed_with_hysteresis(speed, last, expected):
    g = scheduled_gains(ScheduleGains())  # cruise 0.5, agile 3, hysteresis 0.1 m/s
    c = np.zeros(layout.N_CSTATE)
    c[scheduled.S_MODE] = scheduled.MODES.index(last)
    ref = np.zeros(layout.N_REF)
    ref[3:5] = speed * np.array([0.6, 0.8])
    assert scheduled.MODES[scheduled.mode_kernel(ref, c, g)] == expected


def speed_change_refs() -> np.ndarray:
    """A circle of period 8 s (every input keeps moving: pitch, roll, a bobbing altitude,
    a swinging yaw) whose speed rises smoothly (tanh, 0.5 s) from 0.3 to 1 m/s around
    4 s: the cruise threshold 0.5 m/s is crossed near 3.8 s. 12 s."""
    n = 12000
    t = np.arange(n) * DT
    speed = 0.3 + 0.7 * 0.5 * (1.0 + np.tanh((t - 4.0) / 0.5))
    turn = 2.0 * np.pi * t / 8.0
    vel = np.stack([speed * np.cos(turn), speed * np.sin(turn),
                    0.1 * np.sin(2.0 * np.pi * t / 3.0)], axis=1)
    r = refs_at(n, HOVER + np.cumsum(vel, axis=0) * DT, vel)
    r[:, 9] = 0.3 * np.sin(2.0 * np.pi * t / 4.0)
    return r


def switch_jumps(gains: ScheduleGains) -> tuple[np.ndarray, np.ndarray]:
    """Per input (4,): the largest ``|du|`` per sample across the hover -> cruise switch
    (from it until the blend has settled, 5 tau), and the largest in the 1.5 s of flight
    before it and after the blend has settled."""
    f = fly(speed_change_refs(), scheduled_gains(gains), SCHEDULED)
    mode = f.c[:, scheduled.S_MODE]
    k = int(np.argmax(mode == scheduled.M_CRUISE))  # the first sample in cruise
    assert 3500 < k < 4000 and np.all(mode[k:] == scheduled.M_CRUISE)
    assert np.isfinite(f.x).all() and np.abs(f.x[:, 6:8]).max() < 0.2
    du = np.abs(np.diff(f.u, axis=0))  # du[i] = |u[i + 1] - u[i]|
    settle = k + round(5 * max(gains.blend_time_s, 0.01) / DT)
    across = du[k - 1 : settle].max(axis=0)
    steady = np.maximum(du[k - 1500 : k - 1].max(axis=0), du[settle : settle + 1500].max(axis=0))
    return across, steady


def test_mode_switch_is_bumpless():
    across, steady = switch_jumps(ScheduleGains())  # cruise: every bandwidth x 1.2
    print(f"\n|du| per sample across the switch / in steady flight: {across / steady}")
    assert np.all(across <= 2.5 * steady)


def test_an_instant_switch_bumps():  # (what the blend removes: the test above has teeth)
    across, steady = switch_jumps(ScheduleGains(blend_time_s=0.0))
    print(f"\ninstant switch: |du| across / steady: {across / steady}")
    assert np.all(across[1:] > 100.0 * steady[1:])  # the torques (u1: the bob dominates)


def test_agile_bandwidths_are_reached_by_the_first_order_blend():
    gains = ScheduleGains()
    n = 3000
    vel = np.broadcast_to([4.0, 0.0, 0.0], (n, 3))  # agile from the first sample
    refs = refs_at(n, HOVER + np.cumsum(vel, axis=0) * DT, vel)
    refs[:, 6:9] = 0.0
    f = fly(refs, scheduled_gains(gains), SCHEDULED)
    assert np.all(f.c[:, scheduled.S_MODE] == scheduled.M_AGILE)
    # sigma after sample k: the step response 1.5 - 0.5 exp(-(k + 1) dt / tau), exactly.
    k = np.arange(n)[:, None]
    want = 1.5 - 0.5 * np.exp(-(k + 1) * DT / gains.blend_time_s)
    np.testing.assert_allclose(f.c[:, scheduled.S_SC : scheduled.S_SC + 4],
                               np.broadcast_to(want, (n, 4)), rtol=1e-12)
    np.testing.assert_allclose(f.c[:, scheduled.S_SO : scheduled.S_SO + 4],
                               np.broadcast_to(want, (n, 4)), rtol=1e-12)
    assert np.isfinite(f.x).all()


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"agile_speed_mps": 0.4}, r"^agile_speed_mps: "),
    ({"hysteresis_mps": 0.6}, r"^hysteresis_mps: "),
    ({"blend_time_s": -1.0}, r"^blend_time_s: "),
    ({"agile_omega_c_scale": (1.0, 1.0)}, r"^agile_omega_c_scale: expected 3"),
    ({"hover_omega_o_scale": (1.0, 100.0, 1.0)}, r"^hover_omega_o_scale\[1\]: ")])
def test_schedule_gains_refuse_bad_tables(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ScheduleGains(**kwargs)
