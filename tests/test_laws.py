"""The control laws against their closed forms: fast guards for one-line mistakes.

A law can be wrong and still fly: a pitch limit a tenth short on one side, a reference
that drops a term of its extrapolation, a reward with its two weights swapped or a yaw
allocation that gives up half its torque all leave every flight stable, and tests that
check whole flights (settling, formation errors, within tolerances) can pass. Each test
here drives one kernel directly and checks it against the formula its module's docstring
states, or against a property the formula implies, so that such a change fails at once:

- the outer loop's attitude targets (:func:`swarm.control.cascade.cascade_kernel`): the
  tilt limit is symmetric and is the configured one, in every direction, at any yaw;
- the references over a chunk (:func:`swarm.formation.references.reference_kernel`): the pva
  deviation is extrapolated at constant acceleration, and every mode's position, velocity
  and acceleration rows are each other's derivatives;
- the pva consensus law (:func:`swarm.formation.references.pva_rows_kernel`): weights ``1 / d_i``
  over the talkers, a leader on its slot tells its slot, a silent talker's deviation is
  held, not extrapolated;
- the allocation (:func:`swarm.model.dynamics.allocate`): yaw is delivered exactly when it
  fits and otherwise scaled to the most that fits;
- the env's reward (:func:`swarm.env.kernels.reward_kernel`): ``formation_v0``'s formula.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarm.control.cascade import cascade_kernel
from swarm.control.layout import N_REF, S_ACC, T_PHI, T_THETA, TARGET
from swarm.env.kernels import reward_kernel
from swarm.formation import consensus
from swarm.formation.references import (
    N_BASE,
    REF_CONSENSUS,
    REF_CONSENSUS_PV,
    REF_FREE,
    REF_FREE_TURNING,
    REF_TRAJECTORY,
    pva_rows_kernel,
    reference_kernel,
)
from swarm.formation.slots import slots_kernel
from swarm.formation.trajectory import N_TRAJ, T_HEADING
from swarm.model.dynamics import Vehicle, allocate, mix
from swarm.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
PAPER = load_scenario(ROOT / "scenarios" / "paper_step.toml")
V = Vehicle()


# ------------------------------------------------------------------ the tilt limit


def _attitude_targets(tilt_deg: float, direction: float, yaw: float):
    """The outer loop's pitch and roll targets and horizontal acceleration command for
    a drone at rest at yaw ``yaw`` whose reference is 100 m away along ``direction``
    (far enough to saturate any tilt limit)."""
    s = PAPER
    cfg = dataclasses.replace(s.controller, position=dataclasses.replace(
        s.controller.position, tilt_max_deg=tilt_deg))
    g = cfg.packed(s.vehicle, s.dt_s)
    x = np.zeros(12)
    x[2], x[8] = 1.0, yaw
    c = cfg.initial_state(x[None], g[None])[0]
    ref = np.zeros(N_REF)
    ref[0:3] = x[0] + 100.0 * math.cos(direction), x[1] + 100.0 * math.sin(direction), x[2]
    ref[9] = yaw
    w, u, d, tgt = np.empty(4), np.empty(4), np.empty(4), np.empty(TARGET)
    cascade_kernel(x, ref, c, g, s.vehicle.packed, s.dt_s, w, u, d, tgt)
    return tgt[T_THETA], tgt[T_PHI], c[S_ACC:S_ACC + 2].copy()


@pytest.mark.parametrize("tilt_deg", [PAPER.controller.position.tilt_max_deg, 12.0])
@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.3])
def test_saturated_attitude_targets_are_the_tilt_inversion_and_symmetric(tilt_deg, yaw):
    tilt = math.radians(tilt_deg)
    a_lim = PAPER.vehicle.gravity_mps2 * math.tan(tilt)
    thetas, phis = [], []
    # 24 directions relative to the heading: the body axes (k = 0, 6, 12, 18) among them.
    for k in range(24):
        rel = 2.0 * math.pi * k / 24
        th, ph, acc = _attitude_targets(tilt_deg, yaw + rel, yaw)
        # The horizontal command is cut to g tan(tilt) in every direction, keeping it.
        np.testing.assert_allclose(acc, a_lim * np.array([math.cos(yaw + rel),
                                                          math.sin(yaw + rel)]),
                                   rtol=1e-12, atol=1e-12)
        # a_f = a_lim cos(rel), a_l = -a_lim sin(rel): the module docstring's inversion.
        th_want = math.atan(math.tan(tilt) * math.cos(rel))
        ph_want = math.atan(-math.tan(tilt) * math.sin(rel) * math.cos(th_want))
        assert th == pytest.approx(th_want, abs=1e-12)
        assert ph == pytest.approx(ph_want, abs=1e-12)
        thetas.append(th)
        phis.append(ph)
    # Along the body axes the targets reach the configured limit exactly, on both sides.
    for got in (thetas, phis):
        assert max(got) == pytest.approx(tilt, abs=1e-12)
        assert min(got) == pytest.approx(-tilt, abs=1e-12)


# -------------------------------------------------------------------- the references


def _traj(n: int, turning: bool, seed: int = 3) -> np.ndarray:
    """Trajectory rows ``(n, N_TRAJ)``, arbitrary numbers (each mode's deviation is
    checked against the plan's own row, so they need not be consistent); the heading
    columns zero (world frame) unless ``turning``."""
    rng = np.random.default_rng(seed)
    traj = rng.normal(size=(n, N_TRAJ))
    if not turning:
        traj[:, T_HEADING:T_HEADING + 3] = 0.0
    return traj


def _refs(traj: np.ndarray, mode: int, base: np.ndarray, dt: float) -> np.ndarray:
    r, scratch = np.empty((len(traj), N_REF)), np.empty(9)
    for j in range(len(traj)):
        reference_kernel(traj, mode, base, j, dt, r[j], scratch)
    return r


@pytest.mark.parametrize("turning", [False, True])
def test_the_pva_deviation_is_extrapolated_at_constant_acceleration(turning):
    dt, n = 1e-3, 40
    traj = _traj(n, turning)
    base = np.zeros(N_BASE)
    base[0:3] = 1.5, -2.0, 0.5  # the offset
    base[3:12] = 0.3, -0.2, 0.1, 0.8, -0.6, 0.4, 2.0, -3.0, 1.5  # D, D', D''
    slot = _refs(traj, REF_TRAJECTORY, base, dt)  # the same offset, no deviation
    got = _refs(traj, REF_CONSENSUS, base, dt)
    tau = (np.arange(n) * dt)[:, None]
    d, d1, d2 = base[3:6], base[6:9], base[9:12]
    np.testing.assert_allclose(got[:, 0:3] - slot[:, 0:3], d + d1 * tau + 0.5 * d2 * tau**2,
                               rtol=0, atol=1e-13)
    np.testing.assert_allclose(got[:, 3:6] - slot[:, 3:6], d1 + d2 * tau, rtol=0, atol=1e-13)
    np.testing.assert_allclose(got[:, 6:9] - slot[:, 6:9], np.broadcast_to(d2, (n, 3)),
                               rtol=0, atol=1e-13)
    np.testing.assert_array_equal(got[:, 9], traj[:, 9])  # the plan's yaw
    if not turning:  # offsets that do not turn: the slot is the plan plus the offset
        np.testing.assert_allclose(slot[:, 0:3], traj[:, 0:3] + base[0:3], atol=1e-15)
        np.testing.assert_array_equal(slot[:, 3:9], traj[:, 3:9])


@pytest.mark.parametrize("mode", [REF_CONSENSUS, REF_FREE, REF_FREE_TURNING, REF_CONSENSUS_PV])
def test_each_modes_position_velocity_and_acceleration_rows_are_derivatives(mode):
    # Over a chunk every mode moves at constant acceleration (pv: at constant velocity,
    # its acceleration a feed-forward), so central differences of the position rows are
    # the velocity rows, and of the velocity rows the acceleration rows, to round-off.
    dt, n = 1e-3, 30
    traj = _traj(n, turning=False)
    traj[:] = traj[0]  # a plan standing still: only the mode's own motion is left
    traj[:, 3:9] = 0.0
    base = np.zeros(N_BASE)
    base[0:12] = 1.0, 2.0, 3.0, 0.5, -0.5, 0.25, 4.0, -2.0, 1.0, 0.7, -1.5, 0.9
    base[12:15] = 1.2, -2.5, 0.5  # (REF_FREE_TURNING: the offset turning at 0.9 rad/s)
    r = _refs(traj, mode, base, dt)
    # A turning offset's own jerk and snap (w^3 |o|, w^4 |o|) bound the differences'
    # truncation, dt^2 / 6 of them; every other mode's are zero.
    w, o = (base[11], math.hypot(*base[12:14])) if mode == REF_FREE_TURNING else (0.0, 0.0)
    v_fd = (r[2:, 0:3] - r[:-2, 0:3]) / (2 * dt)
    np.testing.assert_allclose(v_fd, r[1:-1, 3:6], rtol=0, atol=1e-9 + dt**2 / 6 * w**3 * o)
    if mode != REF_CONSENSUS_PV:
        a_fd = (r[2:, 3:6] - r[:-2, 3:6]) / (2 * dt)
        np.testing.assert_allclose(a_fd, r[1:-1, 6:9], rtol=0,
                                   atol=1e-9 + dt**2 / 6 * w**4 * o)
        assert np.abs(r[:, 6:9]).max() > 0.5  # (the check is not vacuous)


# ------------------------------------------------------------ the pva consensus law


def _pva(graph: consensus.Graph, kin: np.ndarray, row: np.ndarray, held: np.ndarray,
         heard: np.ndarray | None = None):
    """:func:`pva_rows_kernel` for one copy: ``(mode (N,), base (N, N_BASE))``."""
    n = graph.n
    key = None if heard is None else tuple(heard.tolist())
    mode, base = np.empty((1, n), dtype=np.int64), np.empty((1, n, N_BASE))
    rel = graph.offsets - graph.offsets[graph.leader]
    pva_rows_kernel(kin[None], row, rel, np.zeros((n, 3)), *consensus.talker_lists(graph, key),
                    graph.follower_index, held[None], mode, base)
    return mode[0], base[0]


def test_pva_weights_are_one_over_the_degree_and_a_leader_on_its_slot_tells_the_slot():
    # 1 hears only the leader; 2 hears the leader, 1 and 3; 3 hears 2.
    a = np.zeros((4, 4))
    a[2, 1] = a[2, 3] = a[3, 2] = 1.0
    offsets = np.array([[0.0, 0.0, 0.0], [-1.0, 0.5, 0.0], [-1.0, -0.5, 0.2], [-2.0, 0.0, 0.0]])
    graph = consensus.Graph((0, 1, 2, 3), 0, a, np.array([0.0, 1.0, 1.0, 0.0]), offsets)
    start, talker, weight = consensus.talker_lists(graph)
    for i in graph.followers():
        w = weight[start[i]:start[i + 1]]
        heard = a[i] + graph.pinning[i] * (np.arange(4) == graph.leader)
        np.testing.assert_array_equal(talker[start[i]:start[i + 1]], np.flatnonzero(heard))
        d_i = a[i].sum() + graph.pinning[i]
        np.testing.assert_array_equal(w, 1.0 / d_i)  # w_ij = a_ij / d_i ...
        assert math.isclose(w.sum(), 1.0)  # ... a mean
    row = _traj(1, turning=True)[0]
    slots = np.empty((4, 9))
    slots_kernel(row, offsets, slots)
    dev = np.random.default_rng(5).normal(size=(4, 9))
    dev[0] = 0.0  # the leader exactly on its slot
    mode, base = _pva(graph, slots + dev, row, np.full((4, 9), np.nan))
    assert (mode[1:] == REF_CONSENSUS).all()
    np.testing.assert_allclose(base[2, 3:12], (dev[0] + dev[1] + dev[3]) / 3, atol=1e-15)
    np.testing.assert_allclose(base[3, 3:12], dev[2], atol=1e-15)
    # Follower 1 hears only a leader on its slot: it is told its own slot, to the bit.
    assert (base[1, 3:12] == 0.0).all()
    traj = np.tile(row, (5, 1))
    np.testing.assert_array_equal(_refs(traj, mode[1], base[1], 1e-3)[:, 0:9],
                                  np.tile(slots[1], (5, 1)))


def test_a_follower_that_stops_hearing_holds_its_deviation_without_extrapolating_it():
    # A chain: 1 hears the leader, 2 hears 1.
    a = np.zeros((3, 3))
    a[2, 1] = 1.0
    offsets = np.array([[0.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [-2.0, 0.0, 0.0]])
    graph = consensus.Graph((0, 1, 2), 0, a, np.array([0.0, 1.0, 0.0]), offsets)
    row = _traj(1, turning=False)[0]
    slots = np.empty((3, 9))
    slots_kernel(row, graph.offsets, slots)
    dev = np.zeros((3, 9))
    dev[1] = 0.4, -0.3, 0.2, 1.0, 0.5, -0.5, 2.0, 1.0, -1.0  # drone 1 off its slot, moving
    held = np.full((3, 9), np.nan)
    mode, base = _pva(graph, slots + dev, row, held)  # 2 hears 1: told all of it ...
    np.testing.assert_allclose(base[2, 3:12], dev[1], rtol=0, atol=1e-15)
    mode, silent = _pva(graph, slots + dev, row, held, np.array([True, False, True]))
    # ... then 1 falls silent: 2 keeps the position deviation it last heard, still.
    assert mode[2] == REF_CONSENSUS
    np.testing.assert_array_equal(silent[2, 3:6], base[2, 3:6])
    assert (silent[2, 6:12] == 0.0).all()
    r = _refs(np.tile(row, (5, 1)), mode[2], silent[2], 1e-3)
    assert (r[:, 0:3] == r[0, 0:3]).all() and (r[:, 3:9] == row[3:9]).all()


# ------------------------------------------------------------------ the allocation


@settings(max_examples=300, deadline=None)
@given(st.floats(0.0, 1.2 * V.max_thrust_n), st.floats(-0.05, 0.05), st.floats(-0.05, 0.05),
       st.floats(-0.04, 0.04))
def test_yaw_is_delivered_when_it_fits_else_the_most_that_fits(u1, u2, u3, u4):
    w, flags = allocate(np.array([u1, u2, u3, u4]), V)
    got = mix(w, V)
    s_max, s = V.rotor_speed_max_rad_s**2, w**2
    if not flags & 4:  # yaw comes last but, when there is room, whole
        assert math.isclose(got[3], u4, rel_tol=1e-9, abs_tol=1e-12)
        return
    # Scaled: the same sign, less of it, and no more would fit: a rotor that more yaw
    # would push further (up: w2 and w4 for u4 > 0; down: w1 and w3) sits at its limit.
    assert got[3] * u4 >= -1e-15 and abs(got[3]) <= abs(u4) + 1e-15
    up = np.array([-1.0, 1.0, -1.0, 1.0]) * np.sign(u4)
    at_limit = ((up > 0) & np.isclose(s, s_max, rtol=1e-9)) | ((up < 0) & (s <= 1e-9 * s_max))
    assert at_limit.any()


# -------------------------------------------------------------------- the reward


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(0.0, 1.0))
def test_the_reward_is_formation_v0s_formula(seed, local):
    rng = np.random.default_rng(seed)
    b, n, na = 2, 4, 3
    err = rng.normal(size=(b, n, 3))
    x = rng.uniform(0.0, 2.0, size=(b, n, 3))
    dist = np.linalg.norm(x[:, :, None] - x[:, None], axis=-1)
    dist[:, np.arange(n), np.arange(n)] = np.inf  # (a drone is no neighbour of itself)
    action = rng.normal(size=(b, n, na))
    neutral = rng.normal(size=na)
    before = rng.random((b, n)) < 0.75
    before[:, 0] = True
    new = before & (rng.random((b, n)) < 0.3)
    weights = np.array([1.3, 0.7, 0.05, 10.0, local, 0.9])  # fw, sw, ew, tp, local, min_sep
    out = [np.empty((b, n)) for _ in range(6)]
    reward_kernel(err, dist, action, neutral, before, new, weights, *out)
    form, sep, effort, own, shared, reward = out
    fw, sw, ew, tp, _, min_sep = weights
    want_f = np.linalg.norm(err, axis=-1)
    want_s = np.maximum(0.0, 1.0 - dist / min_sep).sum(axis=-1)
    want_e = ((action - neutral) ** 2).mean(axis=-1)
    want_own = np.where(before, -(fw * want_f + sw * want_s + ew * want_e + tp * new), 0.0)
    mean = want_own.sum(axis=1) / before.sum(axis=1)  # over those alive at the start
    want_reward = np.where(before, local * want_own + (1 - local) * mean[:, None], 0.0)
    for got, want in ((form, want_f), (sep, want_s), (effort, want_e), (own, want_own),
                      (shared, np.where(before, mean[:, None], 0.0)), (reward, want_reward)):
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
