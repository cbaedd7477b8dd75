"""A safety filter between drones: control barrier functions on the commanded acceleration.

Each drone filters its own commanded acceleration ``a_nom`` (3) [m/s^2] so that it keeps
at least ``d`` metres from every neighbour it hears within ``radius``. It needs only its
own state and the neighbours' (positions and velocities, world frame), so every drone
runs it on its own, with no exchange beyond the states it already hears.

The barrier
-----------
For drone ``i`` and neighbour ``j`` (world frame)::

    p = p_i - p_j  [m],   v = v_i - v_j  [m/s],   h = |p|^2 - d^2  [m^2]
    h'  = 2 p.v
    h'' = 2 |v|^2 + 2 p.(a_i - a_j)

``h >= 0`` is the safe set. ``h`` has relative degree two in the acceleration, so the
barrier is the exponential (second-order) one with both poles at ``-lam``::

    h'' + 2 lam h' + lam^2 h >= 0                                              (1)

which keeps ``h(t) >= (h(0) + (h'(0) + lam h(0)) t) e^{-lam t} >= 0`` whenever it starts
with ``h >= 0`` and ``h' + lam h >= 0``. Written out, (1) is::

    p.(a_i - a_j) >= -(|v|^2 + 2 lam p.v + lam^2 h / 2)

Reciprocal sharing: each drone of the pair takes half, so drone ``i``'s own row is::

    p.a_i >= -(|v|^2 + 2 lam p.v + lam^2 h / 2) / 2                            (2)

Drone ``j``, applying the same rule with ``p -> -p``, ``v -> -v``, ensures
``-p.a_j >= `` the same right-hand side, and the two halves add up to (1). The row is
divided through by ``|p|`` for conditioning (``g = p / |p|`` is a unit vector, ``b`` is an
acceleration [m/s^2])::

    g.a_i >= b,   g = p / |p|,   b = -(|v|^2 + 2 lam p.v + lam^2 h / 2) / (2 |p|)

Which neighbours give a row (:func:`constraints`): those with finite position and velocity
and ``|p| < radius``, in the order given. A neighbour closer than ``COINCIDENT_M``
(coincident) has no direction ``p / |p|``, and (2) degenerates (``p = 0``: ``a_i`` drops
out). It gets ``g = v / |v|`` (the way the pair is already drifting apart; like ``p``,
it changes sign from one drone of the pair to the other, so the two push apart) or, when
the velocities also coincide, ``g = +x``; and ``b = accel_max``, the most the box allows
along an axis: push away as hard as allowed. Two drones in exactly the same state both
get ``+x`` (nothing tells them apart), so only the drift of one of them separates them.

The guarantee is for the double integrator ``p'' = a`` with the command realised
exactly; the sampled command (held between filter calls), the lag of the loops that
realise it, and the box (which can make the rows infeasible) are outside it.

The filter
----------
:func:`filter_acceleration` returns the command nearest ``a_nom`` that satisfies the rows
``G a >= b``, with each axis within ``accel_max``::

    min |a - a_nom|^2   s.t.  G a >= b,   -accel_max <= a_k <= accel_max        (3)

by these rules, in order:

1. No rows, or ``a_nom`` satisfies every row (within ``FEASIBLE_TOL`` times the row's
   scale): ``a_nom`` itself (a copy, not clipped: the box bounds only what the filter
   commands), ``UNCHANGED``.
2. Exactly one row ``k`` violated: its projection
   ``a = a_nom + max(0, b_k - g_k.a_nom) g_k / |g_k|^2``. If that satisfies every row and
   the box (within the same tolerance), it solves (3) (the minimum over one half-space
   is feasible for all of them), ``FILTERED``.
3. Otherwise (3) on OSQP, set up afresh each call (no warm start, so the same inputs
   always give the same bits), polished, to ``OSQP_EPS``, with the rows scaled to unit
   normals; a second attempt with other settings if the first does not solve it
   (``OSQP_ATTEMPTS``). Solved, finite and feasible (within ``SOLVED_TOL`` times the
   scale): ``FILTERED``.
4. Otherwise (infeasible, or OSQP failed): the command that least violates the rows,
   ``FALLBACK``::

       min sum_k s_k^2 + w |a - a_nom|^2   s.t.  G a + s >= b,  s >= 0,  box on a  (4)

   always feasible; the small weight ``w = FALLBACK_WEIGHT`` picks, among the least
   violating commands, the one nearest ``a_nom`` (and makes the solution unique). It costs
   at most ``w D^2`` [m^2/s^4] of squared violation, with ``D`` the largest distance from
   ``a_nom`` to a point of the box. If OSQP does not solve (4) either: the best, by
   (4)'s objective, of ``a_nom`` clipped into the box and the answers OSQP stopped at
   (its iteration limit) on (3) and (4).

Whatever the path, a command the filter makes is clipped into the box exactly (OSQP's
answer can overshoot it by its tolerance), and it is never NaN or inf.

Products over the three axes are written out (no ``@``, no ``einsum``), so a row is the
same double whether one neighbour or many are evaluated together (as in
:mod:`swarm.formation.detour`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

UNCHANGED, FILTERED, FALLBACK = 0, 1, 2
""":attr:`Filtered.status`: ``a_nom`` was safe and is returned as it is; the filter moved
it to the nearest safe command (closed form or QP); the rows cannot all hold in the box,
and the command is the one that least violates them."""
STATUS_NAMES = ("unchanged", "filtered", "fallback")
"""The name of each status code, indexed by it."""

# The slots of a state row: position (3) [m], velocity (3) [m/s], then anything.
S_POS, S_VEL, S_END = 0, 3, 6

COINCIDENT_M = 1e-9  # closer than this, a neighbour has no direction p / |p| [m]
# Below this relative speed the velocity gives no direction either [m/s]: the same
# scale as COINCIDENT_M, per second.
COINCIDENT_MPS = 1e-9

# "Satisfies a row" for rules 1 and 2: g.a >= b - FEASIBLE_TOL (1 + |b| + |g| |a|). The
# terms of g.a - b carry rounding of about 1e-16 of their size; 1e-9 of it leaves room
# for the rows' own arithmetic while staying far below anything physical [m/s^2].
FEASIBLE_TOL = 1e-9
# OSQP's answer is accepted if it is feasible to this, on the same scale: polished, it
# is feasible to rounding; unpolished, to about OSQP_EPS times the problem's scale.
SOLVED_TOL = 1e-7
# OSQP's absolute and relative tolerances. Far tighter than a command needs, so that the
# answer is the QP's solution to about 1e-10 m/s^2 and two engines agree to well below
# 1e-9 m; the problem has three variables, so the extra iterations are cheap.
OSQP_EPS = 1e-10
OSQP_MAX_ITER = 20000  # a tight eps on an ill-scaled (4) can take thousands
# Refinement steps of OSQP's polished answer. Its regularisation (delta = 1e-6) is as
# large as (4)'s weight on |a - a_nom|^2, and each step shrinks the error it leaves in a
# by about 3 times: the default 3 leave 2e-2 m/s^2, 30 leave rounding.
OSQP_REFINE_ITER = 30
# The weight of |a - a_nom|^2 in (4) [-]: small against the squared violation it breaks
# ties of, large enough to keep (4)'s Hessian away from singular for OSQP.
FALLBACK_WEIGHT = 1e-6

# OSQP's own settings for each attempt, tried in turn until one solves. ADMM can stall
# (at its iteration limit) on a QP whose rows leave a thin sliver; on random sets of 2-6
# rows, the first fails about 1 in 1000, both about 1 in 3000, those all with an
# inscribed ball under 0.03 m/s^2 (osqp 1.1). The second starts from a larger step
# (rho = 1). A feasible QP both fail on goes to rule 4: its answer is then all but
# feasible (within about FALLBACK_WEIGHT |a - a_nom| where OSQP solves (4)).
OSQP_ATTEMPTS: tuple[dict[str, float], ...] = (
    {"adaptive_rho_interval": 25},
    {"adaptive_rho_interval": 50, "rho": 1.0},
)
_SOLVED = 1  # osqp.SolverStatus.OSQP_SOLVED


@dataclass(frozen=True)
class Barrier:
    """The barrier's parameters: who is constrained, how far apart, how fast it may close."""

    min_separation_m: float  # d: the distance kept from every neighbour [m]
    # Neighbours heard within this are constrained [m]; see rate_per_s for how far out
    # a closing speed needs them heard.
    radius_m: float
    # lam: both poles of (1) [1/s]. It sets the closing speed u that (1) admits at
    # range r, u <= lam (r^2 - d^2) / (2 r), i.e. from r >= (u + sqrt(u^2 + lam^2 d^2))
    # / lam, which radius_m must exceed, and how hard a drone that is not closing may
    # accelerate toward a neighbour: lam^2 (r^2 - d^2) / (4 r). At the position loop's
    # speed (kp = kd = 5: poles at -1.4 and -3.6 rad/s), 5/s lets drones 1.5 m apart
    # manoeuvre at 8 m/s^2 toward each other unfiltered and hears 3 m/s of closing from
    # 1.4 m (d = 0.5 m); 2/s would need 3.6 m for the latter but brakes a formation's
    # turns (1.3 m/s^2 at 1.5 m). The scenario's formation.safety_rate_per_s sets it.
    rate_per_s: float = 5.0
    # |a_k| <= this on each axis [m/s^2]: g tan(30 deg), the cascade's horizontal limit
    # at the default tilt_max_deg (swarm.control.config.PositionGains).
    accel_max_mps2: float = 5.66

    def __post_init__(self) -> None:
        # `not x > 0` also refuses NaN.
        if not self.min_separation_m > 0:
            raise ValueError(f"min_separation_m: must be > 0 m, got {self.min_separation_m}")
        if not self.radius_m > self.min_separation_m:
            raise ValueError(f"radius_m: must be > min_separation_m "
                             f"({self.min_separation_m} m), got {self.radius_m}")
        if not self.rate_per_s > 0:
            raise ValueError(f"rate_per_s: must be > 0 1/s, got {self.rate_per_s}")
        if not self.accel_max_mps2 > 0:
            raise ValueError(f"accel_max_mps2: must be > 0 m/s^2, got {self.accel_max_mps2}")
        for name in ("rate_per_s", "accel_max_mps2"):  # (an infinite radius: hear all)
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name}: must be finite, got {getattr(self, name)}")


def _dot3(g: np.ndarray, a: np.ndarray) -> np.ndarray:
    """``g.a`` row by row, written out: ``g (M, 3)``, ``a (3,)`` -> ``(M,)``."""
    return g[:, 0] * a[0] + g[:, 1] * a[1] + g[:, 2] * a[2]


def constraints(barrier: Barrier, own: np.ndarray,
                others: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The rows (2) of drone ``own`` against its neighbours, normalised by ``|p|``.

    Args:
        barrier: the parameters.
        own: ``(>=6,)`` the drone's state ``[p (3) [m], v (3) [m/s], ...]``, world frame.
        others: ``(K, >=6)`` the neighbours' states, rows as ``own``; ``K`` may be 0.

    Returns:
        ``G (M, 3)`` [-] and ``b (M,)`` [m/s^2] with ``G a >= b`` the rows on the drone's
        acceleration ``a``: one per neighbour with finite position and velocity within
        ``radius_m`` (``|p| < radius_m``), in the order of ``others``. ``G``'s rows are
        unit vectors.

    Raises:
        ValueError: a shape other than those, or a non-finite own position or velocity.
    """
    own = np.asarray(own, dtype=np.float64)
    others = np.asarray(others, dtype=np.float64)
    if own.ndim != 1 or own.shape[0] < S_END:
        raise ValueError(f"own: expected shape (>={S_END},), got {own.shape}")
    if not np.all(np.isfinite(own[:S_END])):
        raise ValueError(f"own: position and velocity must be finite, got {own[:S_END]}")
    if others.size == 0:
        return np.empty((0, 3)), np.empty(0)
    if others.ndim != 2 or others.shape[1] < S_END:
        raise ValueError(f"others: expected shape (K, >={S_END}), got {others.shape}")
    heard = others[np.all(np.isfinite(others[:, :S_END]), axis=1)]
    p = own[S_POS:S_POS + 3] - heard[:, S_POS:S_POS + 3]  # (K, 3) [m]
    v = own[S_VEL:S_VEL + 3] - heard[:, S_VEL:S_VEL + 3]  # (K, 3) [m/s]
    pp = p[:, 0] * p[:, 0] + p[:, 1] * p[:, 1] + p[:, 2] * p[:, 2]  # |p|^2 [m^2]
    r = np.sqrt(pp)  # [m]
    near = r < barrier.radius_m
    p, v, pp, r = p[near], v[near], pp[near], r[near]
    lam, d = barrier.rate_per_s, barrier.min_separation_m
    vv = v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1] + v[:, 2] * v[:, 2]  # |v|^2 [m^2/s^2]
    pv = p[:, 0] * v[:, 0] + p[:, 1] * v[:, 1] + p[:, 2] * v[:, 2]  # p.v [m^2/s]
    h = pp - d * d  # [m^2]
    rhs = -0.5 * (vv + 2.0 * lam * pv + 0.5 * (lam * lam) * h)  # (2)'s right side [m^2/s^2]
    apart = r >= COINCIDENT_M
    safe_r = np.where(apart, r, 1.0)  # (the coincident rows are replaced below)
    g = p / safe_r[:, None]
    b = rhs / safe_r
    for k in np.flatnonzero(~apart):
        speed = math.sqrt(vv[k])  # [m/s]
        g[k] = v[k] / speed if speed >= COINCIDENT_MPS else (1.0, 0.0, 0.0)
        b[k] = barrier.accel_max_mps2
    return g, b


@dataclass(frozen=True)
class Filtered:
    """What :func:`filter_acceleration` returns."""

    acceleration: np.ndarray  # (3,) the command to fly, always finite [m/s^2]
    status: int  # UNCHANGED | FILTERED | FALLBACK (STATUS_NAMES[status])
    active: int  # how many rows were applied (neighbours within the radius)
    # max(0, max(b - G a)) at the returned command [m/s^2]: 0 (or rounding) when feasible
    violation: float


def _tolerance(scale: float, a: np.ndarray, g: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Each row's slack allowance ``scale (1 + |b| + |g| |a|)`` ``(M,)`` [m/s^2]."""
    gn = np.sqrt(g[:, 0] * g[:, 0] + g[:, 1] * g[:, 1] + g[:, 2] * g[:, 2])
    an = math.sqrt(float(a[0] * a[0] + a[1] * a[1] + a[2] * a[2]))
    return scale * (1.0 + np.abs(b) + gn * an)


def _feasible(scale: float, a: np.ndarray, g: np.ndarray, b: np.ndarray) -> bool:
    """Whether ``a`` satisfies every row within :func:`_tolerance` ``(scale)``."""
    return bool(np.all(_dot3(g, a) - b >= -_tolerance(scale, a, g, b)))


def _solve(P: np.ndarray, q: np.ndarray, A: np.ndarray, lo: np.ndarray,
           hi: np.ndarray) -> tuple[np.ndarray | None, list[np.ndarray]]:
    """``argmin x'Px/2 + q'x`` s.t. ``lo <= A x <= hi`` on OSQP, set up afresh for each of
    ``OSQP_ATTEMPTS`` until one solves it: ``(x, unfinished)``, ``x`` None unless one
    solved it to a finite answer, ``unfinished`` the finite answers of those that did
    not (stopped at the iteration limit, say)."""
    import osqp
    from scipy import sparse

    P_csc = sparse.triu(sparse.csc_matrix(P), format="csc")
    A_csc = sparse.csc_matrix(A)
    unfinished: list[np.ndarray] = []
    for attempt in OSQP_ATTEMPTS:
        try:
            # The builtin algebra on every machine: the default takes MKL or CUDA where
            # one is installed, whose arithmetic would give other bits.
            solver = osqp.OSQP(algebra="builtin")
            solver.setup(P=P_csc, q=q, A=A_csc, l=lo, u=hi, verbose=False,
                         warm_starting=False, polishing=True, eps_abs=OSQP_EPS,
                         eps_rel=OSQP_EPS, max_iter=OSQP_MAX_ITER,
                         polish_refine_iter=OSQP_REFINE_ITER,
                         # rho adapted on a count of iterations, never on the clock
                         # (OSQP's time-based rule would make the iterates vary).
                         adaptive_rho=1, **attempt)
            res = solver.solve(raise_error=False)
        except Exception:  # (OSQP refuses data it cannot factor: a failed attempt)
            continue
        if res.x is None:
            continue
        x = np.asarray(res.x, dtype=np.float64)
        if not bool(np.all(np.isfinite(x))):
            continue
        if res.info.status_val == _SOLVED:
            return x, unfinished
        unfinished.append(x)
    return None, unfinished


def _rows(a_nom: np.ndarray, G: np.ndarray,
          b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Checked inputs: ``a_nom (3,)`` finite, and the finite rows of ``G (M, 3)``, ``b (M,)``."""
    a_nom = np.asarray(a_nom, dtype=np.float64)
    G = np.asarray(G, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a_nom.shape != (3,):
        raise ValueError(f"a_nom: expected shape (3,), got {a_nom.shape}")
    if not np.isfinite(a_nom).all():
        raise ValueError(f"a_nom: must be finite, got {a_nom}")
    if G.size == 0 and b.size == 0:
        return a_nom, np.empty((0, 3)), np.empty(0)
    if G.ndim != 2 or G.shape[1] != 3 or b.shape != (G.shape[0],):
        raise ValueError(f"G, b: expected shapes (M, 3) and (M,), got {G.shape} and {b.shape}")
    ok = np.isfinite(G).all(axis=1) & np.isfinite(b)
    return (a_nom, G, b) if ok.all() else (a_nom, G[ok], b[ok])


def _nearest(amax: float, a_nom: np.ndarray, G: np.ndarray,
             b: np.ndarray) -> tuple[np.ndarray | None, list[np.ndarray]]:
    """(3) on OSQP (checked rows): :func:`_solve`'s pair, each answer ``(3,)``."""
    m = G.shape[0]
    # Unit rows (the same half-spaces): OSQP stalls less often on them.
    gn = np.sqrt(G[:, 0] * G[:, 0] + G[:, 1] * G[:, 1] + G[:, 2] * G[:, 2])
    gn = np.where(gn > 0.0, gn, 1.0)
    A = np.vstack([G / gn[:, None], np.eye(3)])
    lo = np.concatenate([b / gn, np.full(3, -amax)])
    hi = np.concatenate([np.full(m, np.inf), np.full(3, amax)])
    return _solve(2.0 * np.eye(3), -2.0 * a_nom, A, lo, hi)


def _least(amax: float, a_nom: np.ndarray, G: np.ndarray,
           b: np.ndarray) -> tuple[np.ndarray | None, list[np.ndarray]]:
    """(4) on OSQP (checked rows): :func:`_solve`'s pair, each answer cut to ``a (3,)``."""
    m = G.shape[0]
    w = FALLBACK_WEIGHT
    # Variables [a (3), s (M)]: rows G a + s >= b, s >= 0, |a_k| <= amax.
    P = np.diag(np.concatenate([np.full(3, 2.0 * w), np.full(m, 2.0)]))
    q = np.concatenate([-2.0 * w * a_nom, np.zeros(m)])
    A = np.block([[G, np.eye(m)],
                  [np.zeros((m, 3)), np.eye(m)],
                  [np.eye(3), np.zeros((3, m))]])
    lo = np.concatenate([b, np.zeros(m), np.full(3, -amax)])
    hi = np.concatenate([np.full(2 * m, np.inf), np.full(3, amax)])
    x, unfinished = _solve(P, q, A, lo, hi)
    return (None if x is None else x[:3]), [u[:3] for u in unfinished]


def nearest_safe(barrier: Barrier, a_nom: np.ndarray, G: np.ndarray,
                 b: np.ndarray) -> np.ndarray | None:
    """The solution of (3) on OSQP, clipped into the box: ``(3,)`` [m/s^2], or None where
    OSQP does not solve it (infeasible rows, or a failure). Rows as
    :func:`filter_acceleration`'s; non-finite ones are dropped."""
    a_nom, G, b = _rows(a_nom, G, b)
    amax = barrier.accel_max_mps2
    x, _ = _nearest(amax, a_nom, G, b)
    return None if x is None else np.clip(x, -amax, amax)


def least_violating(barrier: Barrier, a_nom: np.ndarray, G: np.ndarray,
                    b: np.ndarray) -> np.ndarray | None:
    """The solution of (4) on OSQP, clipped into the box: ``(3,)`` [m/s^2], or None where
    OSQP fails. Rows as :func:`filter_acceleration`'s; non-finite ones are dropped."""
    a_nom, G, b = _rows(a_nom, G, b)
    amax = barrier.accel_max_mps2
    x, _ = _least(amax, a_nom, G, b)
    return None if x is None else np.clip(x, -amax, amax)


def _fallback_cost(a: np.ndarray, a_nom: np.ndarray, G: np.ndarray, b: np.ndarray) -> float:
    """(4)'s objective at ``a`` with the least slack: ``sum max(0, b - G a)^2 + w |a -
    a_nom|^2`` [m^2/s^4]."""
    s = np.maximum(0.0, b - _dot3(G, a))
    e = a - a_nom
    return float(np.sum(s * s)) + FALLBACK_WEIGHT * float(e[0] * e[0] + e[1] * e[1]
                                                          + e[2] * e[2])


def _violation(slack: np.ndarray) -> float:
    """``max(0, max(-slack))`` [m/s^2] of the rows' slack ``g.a - b (M,)``; 0 without rows."""
    return max(0.0, -float(slack.min())) if slack.size else 0.0


def filter_acceleration(barrier: Barrier, a_nom: np.ndarray, G: np.ndarray,
                        b: np.ndarray) -> Filtered:
    """The command nearest ``a_nom`` that satisfies ``G a >= b`` within the box, by the
    rules 1-4 of the module docstring (unchanged, closed form, QP, least violation).

    Args:
        barrier: the parameters (the box is ``|a_k| <= accel_max_mps2``).
        a_nom: ``(3,)`` the nominal command [m/s^2], finite.
        G: ``(M, 3)`` the rows [-] (:func:`constraints`' or any); ``M`` may be 0.
        b: ``(M,)`` their bounds [m/s^2]. A row with a non-finite entry in ``G`` or ``b``
            is dropped.

    Returns:
        The command, its status, the number of rows applied and their largest violation
        at the command.

    Raises:
        ValueError: a non-finite ``a_nom``, or shapes other than those.
    """
    a_nom, G, b = _rows(a_nom, G, b)
    m = G.shape[0]
    amax = barrier.accel_max_mps2
    slack = _dot3(G, a_nom) - b  # (M,) [m/s^2]
    violated = np.flatnonzero(slack < -_tolerance(FEASIBLE_TOL, a_nom, G, b))
    if violated.size == 0:  # rule 1
        return Filtered(a_nom.copy(), UNCHANGED, m, _violation(slack))
    if violated.size == 1:  # rule 2
        k = int(violated[0])
        g = G[k]
        gg = float(g[0] * g[0] + g[1] * g[1] + g[2] * g[2])
        if gg > 0.0:
            a = a_nom + (-float(slack[k]) / gg) * g
            box_tol = FEASIBLE_TOL * (1.0 + amax)
            if bool(np.all(np.abs(a) <= amax + box_tol)) and _feasible(FEASIBLE_TOL, a, G, b):
                a = np.clip(a, -amax, amax)
                return Filtered(a, FILTERED, m, _violation(_dot3(G, a) - b))
    a_qp, tried = _nearest(amax, a_nom, G, b)  # rule 3
    if a_qp is not None:
        a = np.clip(a_qp, -amax, amax)
        if _feasible(SOLVED_TOL, a, G, b):
            return Filtered(a, FILTERED, m, _violation(_dot3(G, a) - b))
    a_lv, unfinished = _least(amax, a_nom, G, b)  # rule 4
    if a_lv is not None:
        a = np.clip(a_lv, -amax, amax)
    else:  # the best of a_nom clipped and OSQP's unfinished answers, by (4)'s objective
        a = np.clip(a_nom, -amax, amax)
        best = _fallback_cost(a, a_nom, G, b)
        for x in (*tried, *unfinished):
            x = np.clip(x, -amax, amax)
            cost = _fallback_cost(x, a_nom, G, b)
            if cost < best:
                a, best = x, cost
    return Filtered(a, FALLBACK, m, _violation(_dot3(G, a) - b))


def safe_acceleration(barrier: Barrier, own: np.ndarray, others: np.ndarray,
                      a_nom: np.ndarray) -> Filtered:
    """Drone ``own``'s command ``a_nom (3,)`` [m/s^2] filtered against its neighbours
    ``others (K, >=6)``: :func:`constraints`, then :func:`filter_acceleration`."""
    G, b = constraints(barrier, own, others)
    return filter_acceleration(barrier, a_nom, G, b)
