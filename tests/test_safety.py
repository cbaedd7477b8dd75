"""The CBF safety filter between drones (:mod:`swarm.formation.safety`).

Closed forms first (the rows of a head-on pair, the projection onto one row, the QP's
answer to two), then properties over random rows and neighbour sets (optimal when
feasible, least violating when not, never NaN, the pair's condition (1) holds), the
same bits twice, and flights of double integrators that the filter keeps apart (and
that collide without it).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize

from swarm.formation.safety import (
    FALLBACK,
    FALLBACK_WEIGHT,
    FILTERED,
    STATUS_NAMES,
    UNCHANGED,
    Barrier,
    Filtered,
    constraints,
    filter_acceleration,
    least_violating,
    nearest_safe,
    safe_acceleration,
)
from swarm.scenario import Formation

D_M = 1.0  # the separation kept [m]
RADIUS_M = 5.0  # neighbours heard within [m]
# (the cases below were worked by hand at this rate)
BARRIER = Barrier(min_separation_m=D_M, radius_m=RADIUS_M, rate_per_s=2.0)
LAM = BARRIER.rate_per_s  # [1/s]
AMAX = BARRIER.accel_max_mps2  # [m/s^2]
NO_ROWS = (np.empty((0, 3)), np.empty(0))


def state(p: tuple[float, float, float], v: tuple[float, float, float]) -> np.ndarray:
    """A state row ``[p [m], v [m/s]]`` ``(6,)``."""
    return np.array([*p, *v], dtype=np.float64)


def row(p: np.ndarray, v: np.ndarray, lam: float = LAM, d: float = D_M) -> tuple[np.ndarray,
                                                                                   float]:
    """Rule (2) divided by ``|p|``, from the module docstring's formula, here in plain
    ``np.dot``: ``(g (3,), b)``."""
    h = float(np.dot(p, p)) - d * d
    rhs = -(float(np.dot(v, v)) + 2.0 * lam * float(np.dot(p, v)) + lam * lam * h / 2.0) / 2.0
    r = float(np.linalg.norm(p))
    return p / r, rhs / r


def squared_violation(a: np.ndarray, G: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``sum_k max(0, b_k - g_k.a)^2`` of each command ``a (..., 3)``."""
    return np.sum(np.maximum(0.0, b - a @ G.T) ** 2, axis=-1)


def box_samples(rng: np.random.Generator, n: int) -> np.ndarray:
    """``n`` commands uniform in the box ``(n, 3)`` [m/s^2], its corners among them."""
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    return np.vstack([AMAX * corners, rng.uniform(-AMAX, AMAX, (n, 3))])


# ---------------------------------------------------------------------------------------
# parameters and codes


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"min_separation_m": 0.0, "radius_m": 5.0}, "min_separation_m"),
    ({"min_separation_m": -1.0, "radius_m": 5.0}, "min_separation_m"),
    ({"min_separation_m": math.nan, "radius_m": 5.0}, "min_separation_m"),
    ({"min_separation_m": 1.0, "radius_m": 1.0}, "radius_m"),
    ({"min_separation_m": 1.0, "radius_m": 0.5}, "radius_m"),
    ({"min_separation_m": 1.0, "radius_m": 5.0, "rate_per_s": 0.0}, "rate_per_s"),
    ({"min_separation_m": 1.0, "radius_m": 5.0, "rate_per_s": -2.0}, "rate_per_s"),
    ({"min_separation_m": 1.0, "radius_m": 5.0, "rate_per_s": math.inf}, "rate_per_s"),
    ({"min_separation_m": 1.0, "radius_m": 5.0, "accel_max_mps2": 0.0}, "accel_max_mps2"),
    ({"min_separation_m": 1.0, "radius_m": 5.0, "accel_max_mps2": -1.0}, "accel_max_mps2"),
])
def test_barrier_refuses_bad_parameters(kwargs: dict, field: str) -> None:
    with pytest.raises(ValueError, match=rf"^{field}: "):
        Barrier(**kwargs)


def test_barrier_defaults_and_infinite_radius() -> None:
    b = Barrier(min_separation_m=0.5, radius_m=math.inf)
    assert b.rate_per_s == Formation().safety_rate_per_s  # (the scenario's default too)
    assert b.accel_max_mps2 == pytest.approx(9.81 * math.tan(math.radians(30.0)), abs=5e-3)


def test_status_names_follow_the_codes() -> None:
    assert (UNCHANGED, FILTERED, FALLBACK) == (0, 1, 2)
    assert STATUS_NAMES[UNCHANGED] == "unchanged"
    assert STATUS_NAMES[FILTERED] == "filtered"
    assert STATUS_NAMES[FALLBACK] == "fallback"


# ---------------------------------------------------------------------------------------
# closed forms


# Drone i at the origin flying +x at 2 m/s, neighbour j 3 m ahead flying -x at 2 m/s:
# p = (-3, 0, 0), v = (4, 0, 0), h = 9 - 1 = 8, and (2): -3 a_x >= -(16 - 48 + 16) / 2 = 8.
OWN = state((0.0, 0.0, 0.0), (2.0, 0.0, 0.0))
AHEAD = state((3.0, 0.0, 0.0), (-2.0, 0.0, 0.0))


def test_head_on_rows_by_hand() -> None:
    G, b = constraints(BARRIER, OWN, AHEAD[None])
    np.testing.assert_allclose(G, [[-1.0, 0.0, 0.0]], atol=0)
    np.testing.assert_allclose(b, [8.0 / 3.0], rtol=1e-15)
    g, bb = row(OWN[:3] - AHEAD[:3], OWN[3:] - AHEAD[3:])
    np.testing.assert_allclose(G[0], g, rtol=1e-15)
    assert b[0] == pytest.approx(bb, rel=1e-15)


def test_closed_form_projection_onto_one_row() -> None:
    a_nom = np.array([0.5, 0.3, -0.2])
    g, b = row(OWN[:3] - AHEAD[:3], OWN[3:] - AHEAD[3:])
    expected = a_nom + max(0.0, b - float(g @ a_nom)) * g / float(g @ g)  # (-8/3, 0.3, -0.2)
    out = safe_acceleration(BARRIER, OWN, AHEAD[None], a_nom)
    assert out.status == FILTERED
    assert out.active == 1
    np.testing.assert_allclose(out.acceleration, expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(out.acceleration, [-8.0 / 3.0, 0.3, -0.2], atol=1e-12)
    assert out.violation <= 1e-12
    # The same single row on OSQP.
    G, bv = constraints(BARRIER, OWN, AHEAD[None])
    qp = nearest_safe(BARRIER, a_nom, G, bv)
    assert qp is not None
    np.testing.assert_allclose(qp, expected, atol=1e-6)


def test_two_violated_rows_go_to_osqp_and_agree_with_the_projection(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """A second, looser copy of the row: two rows violated, so rule 2 does not apply and
    the QP runs; its answer is still the projection onto the tighter row."""
    import osqp

    a_nom = np.array([0.5, 0.3, -0.2])
    G, b = constraints(BARRIER, OWN, AHEAD[None])
    calls: list[int] = []
    real = osqp.OSQP.solve

    def counted(self: osqp.OSQP, *args: object, **kwargs: object) -> object:
        calls.append(1)
        return real(self, *args, **kwargs)

    monkeypatch.setattr(osqp.OSQP, "solve", counted)
    out = filter_acceleration(BARRIER, a_nom, np.vstack([G, G]), np.array([b[0], b[0] - 0.5]))
    assert calls, "the QP path did not run"
    assert out.status == FILTERED
    assert out.active == 2
    np.testing.assert_allclose(out.acceleration, [-8.0 / 3.0, 0.3, -0.2], atol=1e-6)
    calls.clear()
    filter_acceleration(BARRIER, a_nom, G, b)
    assert not calls, "one violated row should not need OSQP"


def test_qp_answer_to_two_orthogonal_rows() -> None:
    """``a_x >= 1`` and ``a_y >= 1`` from ``a_nom = 0``: the corner ``(1, 1, 0)``."""
    out = filter_acceleration(BARRIER, np.zeros(3), np.eye(3)[:2], np.ones(2))
    assert out.status == FILTERED
    np.testing.assert_allclose(out.acceleration, [1.0, 1.0, 0.0], atol=1e-9)


def test_projection_outside_the_box_goes_to_the_qp() -> None:
    """One row ``a_x + a_y >= 10``: its projection ``(5, 5, 0)`` fits the box, but from
    ``a_nom = (-4, 4, 0)`` it is ``(1, 9, 0)``, outside; the QP's answer is the box's
    point nearest ``a_nom`` on the row, ``(10 - AMAX, AMAX, 0)``."""
    g = np.array([[1.0, 1.0, 0.0]])
    out = filter_acceleration(BARRIER, np.array([-4.0, 4.0, 0.0]), g, np.array([10.0]))
    assert out.status == FILTERED
    np.testing.assert_allclose(out.acceleration, [10.0 - AMAX, AMAX, 0.0], atol=1e-7)
    assert np.all(np.abs(out.acceleration) <= AMAX)


def test_projection_a_rounding_past_the_box_is_clipped() -> None:
    """``a_x >= AMAX (1 + 1e-13)``: its projection overshoots the box by less than the
    tolerance, so rule 2 answers, with the command clipped to ``AMAX`` exactly."""
    bound = AMAX * (1.0 + 1e-13)
    out = filter_acceleration(BARRIER, np.array([0.0, 1.0, 2.0]), np.eye(3)[:1],
                              np.array([bound]))
    assert out.status == FILTERED
    assert np.array_equal(out.acceleration, [AMAX, 1.0, 2.0])
    assert out.violation == pytest.approx(bound - AMAX, abs=1e-15)


# ---------------------------------------------------------------------------------------
# unchanged


def test_neighbours_outside_the_radius_change_nothing() -> None:
    a_nom = np.array([9.0, -7.0, 0.1])  # outside the box, and still returned as it is
    far = np.array([state((RADIUS_M, 0.0, 0.0), (-5.0, 0.0, 0.0)),
                    state((0.0, -4.0, -3.0), (0.0, 5.0, 5.0))])  # |p| = 5: not within
    out = safe_acceleration(BARRIER, OWN, far, a_nom)
    assert out.status == UNCHANGED
    assert out.active == 0
    assert out.violation == 0.0
    assert np.array_equal(out.acceleration, a_nom)
    assert out.acceleration is not a_nom


def test_safe_nominal_is_returned_bit_for_bit() -> None:
    """A neighbour within the radius that moves away: one row, which ``a_nom`` meets."""
    a_nom = np.array([0.1 + 0.2, -1.0 / 3.0, 7.5])
    receding = state((2.0, 0.5, 0.0), (3.0, 0.0, 0.0))
    out = safe_acceleration(BARRIER, OWN, receding[None], a_nom)
    assert out.status == UNCHANGED
    assert out.active == 1
    assert out.violation == 0.0
    assert np.array_equal(out.acceleration, a_nom)


def test_on_the_boundary_is_unchanged() -> None:
    G, b = constraints(BARRIER, OWN, AHEAD[None])
    a_nom = np.array([-8.0 / 3.0, 1.0, 1.0])
    out = filter_acceleration(BARRIER, a_nom, G, b)
    assert out.status == UNCHANGED
    assert np.array_equal(out.acceleration, a_nom)
    assert filter_acceleration(BARRIER, a_nom, *NO_ROWS).status == UNCHANGED


def test_bad_inputs() -> None:
    with pytest.raises(ValueError, match="a_nom"):
        filter_acceleration(BARRIER, np.array([0.0, math.nan, 0.0]), *NO_ROWS)
    with pytest.raises(ValueError, match="a_nom"):
        filter_acceleration(BARRIER, np.zeros(2), *NO_ROWS)
    with pytest.raises(ValueError, match="own"):
        constraints(BARRIER, state((0.0, math.inf, 0.0), (0.0, 0.0, 0.0)), AHEAD[None])
    with pytest.raises(ValueError, match="others"):
        constraints(BARRIER, OWN, np.zeros((2, 5)))


def test_non_finite_rows_are_dropped() -> None:
    G = np.array([[1.0, 0.0, 0.0], [math.nan, 0.0, 0.0], [0.0, 1.0, 0.0]])
    b = np.array([1.0, 1.0, math.inf])
    out = filter_acceleration(BARRIER, np.zeros(3), G, b)
    assert out.active == 1
    assert out.status == FILTERED
    np.testing.assert_allclose(out.acceleration, [1.0, 0.0, 0.0], atol=1e-12)


# ---------------------------------------------------------------------------------------
# the coincident rule and the rows of many neighbours


def test_coincident_neighbour_pushes_apart_along_the_drift() -> None:
    own = state((1.0, 2.0, 3.0), (0.0, 0.5, 0.0))
    same_place = state((1.0, 2.0, 3.0), (0.0, -0.5, 0.0))
    G, b = constraints(BARRIER, own, same_place[None])
    np.testing.assert_array_equal(G, [[0.0, 1.0, 0.0]])
    np.testing.assert_array_equal(b, [AMAX])
    G2, b2 = constraints(BARRIER, same_place, own[None])  # the partner: the other way
    np.testing.assert_array_equal(G2, -G)
    np.testing.assert_array_equal(b2, b)
    twin = constraints(BARRIER, own, own[None])  # the same state: +x, by the rule
    np.testing.assert_array_equal(twin[0], [[1.0, 0.0, 0.0]])
    out = safe_acceleration(BARRIER, own, same_place[None], np.array([0.3, 0.0, -0.4]))
    np.testing.assert_allclose(out.acceleration, [0.3, AMAX, -0.4], atol=1e-12)
    assert out.status == FILTERED


def test_rows_are_the_same_bits_alone_or_together() -> None:
    rng = np.random.default_rng(7)
    own = np.concatenate([rng.normal(size=6), [9.0, 9.0]])  # (extra columns are ignored)
    others = np.hstack([own[:3] + rng.uniform(-3.0, 3.0, (5, 3)), rng.normal(size=(5, 3))])
    G, b = constraints(BARRIER, own, others)
    rows = [constraints(BARRIER, own, o[None]) for o in others]
    kept = [r for r in rows if r[0].shape[0]]
    assert len(kept) == G.shape[0] > 0
    assert np.array_equal(G, np.vstack([r[0] for r in kept]))
    assert np.array_equal(b, np.concatenate([r[1] for r in kept]))


# ---------------------------------------------------------------------------------------
# optimal when feasible


MARGIN = 0.05  # the radius of a ball of commands that meets every random row [m/s^2]


@st.composite
def feasible_rows(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(a_nom, G, b, a_star)``: 2-6 rows (of norm 0.1 to 3) that the ball of
    ``MARGIN`` around ``a_star``, strictly inside the box, meets. (A sliver of a feasible
    set can stall OSQP: that goes to the fallback by design, and has its own test.)"""
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    m = draw(st.integers(2, 6))
    a_star = rng.uniform(-0.9, 0.9, 3) * AMAX
    G = rng.normal(size=(m, 3)) * rng.uniform(0.1, 3.0, (m, 1))
    slack = rng.uniform(0.0, 2.0, m) * (rng.random(m) < 0.6)  # some rows nearly tight
    b = G @ a_star - (MARGIN + slack) * np.linalg.norm(G, axis=1)
    a_nom = rng.uniform(-10.0, 10.0, 3)
    return a_nom, G, b, a_star


@settings(max_examples=60, deadline=None)
@given(feasible_rows())
def test_nearest_safe_command_is_optimal(case: tuple[np.ndarray, ...]) -> None:
    a_nom, G, b, a_star = case
    out = filter_acceleration(BARRIER, a_nom, G, b)
    a = out.acceleration
    assert out.status in (UNCHANGED, FILTERED)
    assert out.active == G.shape[0]
    assert np.all(G @ a >= b - 1e-6)
    if out.status == UNCHANGED:
        assert np.array_equal(a, a_nom)
        return
    assert np.all(np.abs(a) <= AMAX)
    assert out.violation <= 1e-6
    cost = float(np.sum((a - a_nom) ** 2))
    # SLSQP on the same QP, from the known feasible point; a_star bounds it too.
    ref = minimize(lambda x: float(np.sum((x - a_nom) ** 2)), a_star,
                   jac=lambda x: 2.0 * (x - a_nom), method="SLSQP",
                   bounds=[(-AMAX, AMAX)] * 3,
                   constraints=[{"type": "ineq", "fun": lambda x: G @ x - b, "jac": lambda x: G}],
                   options={"ftol": 1e-12, "maxiter": 500})
    best = float(np.sum((a_star - a_nom) ** 2))
    if np.all(G @ ref.x >= b - 1e-9) and np.all(np.abs(ref.x) <= AMAX + 1e-9):
        best = min(best, float(ref.fun))
    assert cost <= best + 1e-6
    # No feasible point of the box is nearer a_nom.
    pts = box_samples(np.random.default_rng(1), 4000)
    ok = np.all(pts @ G.T >= b, axis=1)
    if ok.any():
        assert cost <= float(np.min(np.sum((pts[ok] - a_nom) ** 2, axis=1))) + 1e-9


def test_sliver_that_stalls_osqp_still_gives_a_nearly_safe_command() -> None:
    """Five rows whose feasible set is a thin sliver (found by a random search): OSQP
    stops at its iteration limit on (3) and on (4) (osqp 1.1). Whichever path answers,
    the command must be all but feasible; ``a_nom`` clipped into the box, the last resort,
    misses a row by 12.8 m/s^2."""
    a_nom = np.array([6.281990969381411, 5.434677528418394, 9.07401471582719])
    G = np.array([[0.7146852926536882, 2.2606592273216077, -2.868207130458352],
                  [-0.7558843719298852, -5.891066295776494, 0.5453111211893437],
                  [0.4740462779996834, 5.387074289694606, -4.528611962628221],
                  [0.01608518370196952, 0.763499391002201, 0.40589133542847494],
                  [-2.7386183867285343, 0.2738213001838912, 0.7994202627076129]])
    b = np.array([5.657185223253828, -20.414373599681152, 14.906497708583593,
                  3.035421124972642, 0.09544452459442088])
    a_star = np.array([0.08192523569798704, 3.531786993031147, 0.8317155226323523])
    assert np.all(G @ a_star >= b - 1e-12)  # (feasible)
    assert np.max(b - G @ np.clip(a_nom, -AMAX, AMAX)) > 10.0
    out = filter_acceleration(BARRIER, a_nom, G, b)
    assert out.status in (FILTERED, FALLBACK)
    assert np.all(np.abs(out.acceleration) <= AMAX)
    assert out.violation <= 1e-2
    assert float(np.sum((out.acceleration - a_nom) ** 2)) <= float(
        np.sum((a_star - a_nom) ** 2)) + 1e-2


# ---------------------------------------------------------------------------------------
# least violating when infeasible


def least_violation_bound(a_nom: np.ndarray) -> float:
    """The docstring's bound on how much more than the least squared violation (4)'s
    answer may have: ``w D^2``, ``D`` the farthest point of the box from ``a_nom``."""
    far = np.sum((np.abs(a_nom) + AMAX) ** 2)
    return FALLBACK_WEIGHT * float(far) + 1e-9


def test_contradictory_rows_fall_back_to_the_least_violation() -> None:
    """``a_x >= 1`` and ``a_x <= -1``: least violated at ``a_x = 0`` (both by 1), and the
    other axes stay at ``a_nom``'s."""
    G = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    b = np.array([1.0, 1.0])
    a_nom = np.array([0.7, 2.0, -3.0])
    out = filter_acceleration(BARRIER, a_nom, G, b)
    assert out.status == FALLBACK
    assert out.active == 2
    # (1 - x)^2 + (1 + x)^2 + w (x - 0.7)^2 is least at x = 0.7 w / (2 + w).
    w = FALLBACK_WEIGHT
    np.testing.assert_allclose(out.acceleration, [0.7 * w / (2 + w), 2.0, -3.0], atol=1e-8)
    assert out.violation == pytest.approx(1.0, abs=1e-6)
    pts = box_samples(np.random.default_rng(2), 20000)
    mine = float(squared_violation(out.acceleration, G, b))
    assert mine <= float(np.min(squared_violation(pts, G, b))) + least_violation_bound(a_nom)


def test_boxed_in_falls_back_to_the_least_violation() -> None:
    """Six neighbours 0.8 m away (inside d) on every side, each closing at 1 m/s: every
    row asks to push away from one of them, and opposite rows cannot both hold."""
    own = state((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    others = np.array([np.concatenate([0.8 * s * e, -1.0 * s * e])  # [m], [m/s]
                       for e in np.eye(3) for s in (1.0, -1.0)])
    a_nom = np.array([1.0, -2.0, 0.5])
    out = safe_acceleration(BARRIER, own, others, a_nom)
    assert out.status == FALLBACK
    assert out.active == 6
    assert np.all(np.isfinite(out.acceleration))
    assert np.all(np.abs(out.acceleration) <= AMAX)
    assert out.violation > 1.0
    G, b = constraints(BARRIER, own, others)
    # p = (-0.8, 0, 0), v = (1, 0, 0), h = -0.36: b = (3.2 + 0.72 - 1) / 2 / 0.8 = 1.825.
    np.testing.assert_allclose(b, 1.825, rtol=1e-12)
    pts = box_samples(np.random.default_rng(3), 20000)
    mine = float(squared_violation(out.acceleration, G, b))
    assert mine <= float(np.min(squared_violation(pts, G, b))) + least_violation_bound(a_nom)
    lv = least_violating(BARRIER, a_nom, G, b)
    assert lv is not None and np.array_equal(lv, out.acceleration)


# ---------------------------------------------------------------------------------------
# random neighbour sets


KINDS = ("near", "near", "coincident", "twin", "nan", "far")


@st.composite
def neighbourhoods(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(own (6,), others (K, 6), a_nom (3,))``: 0-8 neighbours, near, coincident (same
    place; or the same state), with a NaN or inf, or beyond the radius."""
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    own = np.concatenate([rng.uniform(-3.0, 3.0, 3), rng.uniform(-3.0, 3.0, 3)])
    kinds = draw(st.lists(st.sampled_from(KINDS), min_size=0, max_size=8))
    rows = []
    for kind in kinds:
        v = rng.uniform(-5.0, 5.0, 3)
        if kind == "near":
            rows.append(np.concatenate([own[:3] + rng.uniform(-4.0, 4.0, 3), v]))
        elif kind == "coincident":
            rows.append(np.concatenate([own[:3], v]))
        elif kind == "twin":
            rows.append(own.copy())
        elif kind == "nan":
            r = np.concatenate([own[:3] + rng.uniform(-1.0, 1.0, 3), v])
            r[rng.integers(6)] = (math.nan, math.inf, -math.inf)[rng.integers(3)]
            rows.append(r)
        else:
            u = rng.normal(size=3)
            rows.append(np.concatenate([own[:3] + u / np.linalg.norm(u) * RADIUS_M
                                        * rng.uniform(1.0, 2.0), v]))
    others = np.array(rows).reshape(-1, 6)
    return own, others, rng.uniform(-10.0, 10.0, 3)


@settings(max_examples=80, deadline=None)
@given(neighbourhoods())
def test_random_neighbourhoods_never_give_nan(case: tuple[np.ndarray, ...]) -> None:
    own, others, a_nom = case
    out = safe_acceleration(BARRIER, own, others, a_nom)
    assert isinstance(out, Filtered)
    assert out.acceleration.shape == (3,)
    assert np.all(np.isfinite(out.acceleration))
    assert math.isfinite(out.violation) and out.violation >= 0.0
    assert out.status in (UNCHANGED, FILTERED, FALLBACK)
    finite = others[np.all(np.isfinite(others), axis=1)]
    dp = own[:3] - finite[:, :3]
    assert out.active == int(np.sum(np.sqrt(np.sum(dp * dp, axis=1)) < RADIUS_M))
    if out.status == UNCHANGED:
        assert np.array_equal(out.acceleration, a_nom)
    else:
        assert np.all(np.abs(out.acceleration) <= AMAX)
    if out.status == FILTERED:
        _, b = constraints(BARRIER, own, others)
        assert out.violation <= 1e-6 * (1.0 + float(np.max(np.abs(b))))


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_the_pair_keeps_its_barrier_condition(seed: int) -> None:
    """Two drones that each filter against the other: where neither falls back, their
    accelerations meet (1), ``h'' + 2 lam h' + lam^2 h >= 0``, each having taken half."""
    rng = np.random.default_rng(seed)
    si = np.concatenate([rng.uniform(-2.0, 2.0, 3), rng.uniform(-4.0, 4.0, 3)])
    # Within the radius (|p| <= 2.5 sqrt(3) < 5 m): each hears the other.
    sj = np.concatenate([si[:3] + rng.uniform(-2.5, 2.5, 3), rng.uniform(-4.0, 4.0, 3)])
    toward = (sj[:3] - si[:3]) / max(float(np.linalg.norm(sj[:3] - si[:3])), 1e-9)
    # Nominal commands that mostly push them together, so that the filter has work.
    oi = safe_acceleration(BARRIER, si, sj[None], rng.uniform(-2.0, 2.0, 3) + 3.0 * toward)
    oj = safe_acceleration(BARRIER, sj, si[None], rng.uniform(-2.0, 2.0, 3) - 3.0 * toward)
    assert oi.active == oj.active == 1
    if FALLBACK in (oi.status, oj.status):
        return
    p, v = si[:3] - sj[:3], si[3:] - sj[3:]
    h = p @ p - D_M * D_M
    hd = 2.0 * p @ v
    hdd = 2.0 * v @ v + 2.0 * p @ (oi.acceleration - oj.acceleration)
    scale = 1.0 + abs(hdd) + abs(2 * LAM * hd) + abs(LAM * LAM * h)
    assert hdd + 2.0 * LAM * hd + LAM * LAM * h >= -1e-9 * scale


# ---------------------------------------------------------------------------------------
# the same bits


@pytest.mark.parametrize(("a_nom", "G", "b", "status"), [
    (np.array([0.5, 0.3, -0.2]), np.array([[-1.0, 0.0, 0.0]]), np.array([8.0 / 3.0]), FILTERED),
    (np.array([0.1, -0.2, 0.3]), np.array([[1.0, 0.2, 0.0], [0.3, 1.0, -0.1], [0.0, 0.4, 1.0]]),
     np.array([1.0, 1.5, 0.7]), FILTERED),
    (np.array([0.7, 2.0, -3.0]), np.array([[1.0, 0.1, 0.0], [-1.0, 0.0, 0.2]]),
     np.array([4.0, 4.0]), FALLBACK),
])
def test_same_inputs_same_bits(a_nom: np.ndarray, G: np.ndarray, b: np.ndarray,
                               status: int) -> None:
    first = filter_acceleration(BARRIER, a_nom, G, b)
    filter_acceleration(BARRIER, -a_nom, G[::-1] * 1.5, b[::-1] + 0.25)  # (no state leaks)
    second = filter_acceleration(BARRIER, a_nom.copy(), G.copy(), b.copy())
    assert first.status == second.status == status
    assert np.array_equal(first.acceleration, second.acceleration)
    assert first.violation == second.violation
    assert first.active == second.active


# ---------------------------------------------------------------------------------------
# flights


DT_S = 1e-3  # integration step [s]
EVERY = 20  # integration steps per filter call: 50 Hz, held in between
KP, KD = 3.0, 3.0  # the PD to each drone's reference [1/s^2], [1/s]

Reference = Callable[[float], tuple[np.ndarray, np.ndarray]]


def fly(x0: np.ndarray, reference: Reference, duration_s: float,
        barrier: Barrier | None) -> tuple[float, list[int]]:
    """Double integrators ``x0 (N, 6)`` flying the PD to ``reference(t) -> (r (N, 3) [m],
    r' (N, 3) [m/s])`` (limited to the box), each filtering against all the others when
    ``barrier`` is given: the smallest distance between any two over the run [m], and
    the statuses."""
    x = x0.astype(np.float64).copy()
    n = x.shape[0]
    a = np.zeros((n, 3))
    closest = math.inf
    statuses: list[int] = []
    for step in range(round(duration_s / DT_S)):
        if step % EVERY == 0:
            r, rd = reference(step * DT_S)
            a_nom = np.clip(KP * (r - x[:, :3]) + KD * (rd - x[:, 3:]), -AMAX, AMAX)
            for i in range(n):
                if barrier is None:
                    a[i] = a_nom[i]
                    continue
                out = safe_acceleration(barrier, x[i], np.delete(x, i, axis=0), a_nom[i])
                a[i] = out.acceleration
                statuses.append(out.status)
        x[:, :3] += x[:, 3:] * DT_S + 0.5 * a * DT_S * DT_S
        x[:, 3:] += a * DT_S
        gaps = x[:, None, :3] - x[None, :, :3]
        dist = np.sqrt(np.sum(gaps * gaps, axis=-1))[np.triu_indices(n, 1)]
        closest = min(closest, float(dist.min()))
    return closest, statuses


def ramp(start: np.ndarray, goal: np.ndarray, speed_mps: float) -> Reference:
    """References from ``start (N, 3)`` to ``goal (N, 3)`` at ``speed_mps``, then held."""
    span = goal - start
    length = np.linalg.norm(span, axis=1, keepdims=True)
    unit = span / length

    def reference(t: float) -> tuple[np.ndarray, np.ndarray]:
        s = np.minimum(speed_mps * t, length)
        return start + unit * s, np.where(s < length, speed_mps * unit, 0.0)

    return reference


def test_head_on_pair_stays_apart() -> None:
    """2 m/s each toward goals past each other, 0.2 m off the same line."""
    start = np.array([[-6.0, 0.1, 0.0], [6.0, -0.1, 0.0]])
    goal = np.array([[6.0, 0.1, 0.0], [-6.0, -0.1, 0.0]])
    x0 = np.hstack([start, [[2.0, 0.0, 0.0], [-2.0, 0.0, 0.0]]])
    reference = ramp(start, goal, 2.0)
    bare, _ = fly(x0, reference, 7.0, None)
    assert bare < 0.5 * D_M  # (without the filter they nearly meet)
    closest, statuses = fly(x0, reference, 7.0, BARRIER)
    assert closest >= D_M - 0.02
    assert FILTERED in statuses


def test_three_converging_drones_stay_apart() -> None:
    """Three drones 5 m out, each flying at 2 m/s to the same point."""
    angles = np.radians([90.0, 210.0, 330.0])
    start = 5.0 * np.stack([np.cos(angles), np.sin(angles), np.zeros(3)], axis=1)
    goal = np.zeros((3, 3))
    x0 = np.hstack([start, -2.0 * start / 5.0])
    reference = ramp(start, goal, 2.0)
    bare, _ = fly(x0, reference, 5.0, None)
    assert bare < 0.5 * D_M
    closest, statuses = fly(x0, reference, 5.0, BARRIER)
    assert closest >= D_M - 0.02
    assert FILTERED in statuses
