"""Linear MPC on the position loops: the ``mpc`` kind's outer loop, above LADRC inner loops.

Every ``1 / rate_hz`` seconds it solves one quadratic programme for the horizontal
acceleration command ``a = (a_x, a_y)`` and holds its first step until the next solve
(the altitude stays with the LADRC altitude loop). The model is the outer loop's own:
a double integrator per axis, sampled at ``h = 1 / rate_hz``::

    p_{k+1} = p_k + h v_k + h^2 / 2 a_k,    v_{k+1} = v_k + h a_k

over ``N = horizon`` steps, from the measured position and velocity. The reference
ahead is not known to a drone (a consensus follower's depends on its neighbours), so it
is extrapolated from the current reference row at constant acceleration:
``r_k = r + r' kh + r'' (kh)^2 / 2``. The cost, over both axes::

    sum_k=1..N  q_p |p_k - r_k|^2 + q_v |v_k - r'_k|^2
  + sum_k=0..N-1  r_a |a_k - r''|^2 + r_d |a_k - a_{k-1}|^2    (a_{-1}: the last command)

in condensed form (the accelerations are the only variables, ``2N``). The constraint is
the tilt and thrust limit, ``|a_k| <= a_max`` with ``a_max = min(g tan(tilt_max),
sqrt((T_max / m)^2 - g^2))``, as the octagon inscribed in that circle (8 linear
inequalities a step), so that the QP stays linear-constrained. The Hessian and the
constraints do not change; each solve updates the linear term and is warm-started from
the previous solution (OSQP). With the position observer on, the kernel subtracts its
disturbance estimate from the command afterwards, as it does for the PD outer loop.

OSQP is an optional dependency (``pip install 'ladrc-swarm[mpc]'``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from swarm.control.layout import G_X, S_X
from swarm.model.dynamics import Vehicle
from swarm.ranges import check_ranges, spec

# The kind's own slots: samples between solves; its state: samples left until the next
# solve, and the command it holds (2) [m/s^2].
G_MPC_EVERY = G_X
S_MPC_WAIT, S_MPC_ACC = S_X, S_X + 1

OCTAGON = 8  # the sides of the polygon inscribed in the acceleration limit


@dataclass(frozen=True)
class MpcGains:
    """The ``[controller.mpc]`` table (the inner loops are ``[controller.ladrc]``'s)."""

    rate_hz: float = spec(50.0, lo=1.0, hi=1000.0, unit="Hz",  # [Hz]
                          doc="solves per second; the command is held in between")
    horizon: int = spec(20, lo=2, hi=200, doc="prediction steps of 1 / rate_hz each")
    q_position: float = spec(10.0, lo=0.0, hi=1e6, unit="1/m^2",  # [1/m^2]
                             doc="weight on the position error")
    q_velocity: float = spec(2.0, lo=0.0, hi=1e6, unit="s^2/m^2",  # [s^2/m^2]
                             doc="weight on the velocity error")
    r_accel: float = spec(0.05, lo=1e-9, hi=1e6, unit="s^4/m^2",  # [s^4/m^2]
                          doc="weight on the acceleration's departure from the reference's")
    r_delta: float = spec(0.5, lo=0.0, hi=1e6, unit="s^4/m^2",  # [s^4/m^2]
                          doc="weight on the change of acceleration from step to step")

    def __post_init__(self) -> None:
        check_ranges(self)
        if self.q_position <= 0 and self.q_velocity <= 0:
            raise ValueError("q_position: q_position and q_velocity cannot both be 0")

    def samples_per_solve(self, dt: float) -> int:
        """Control samples of ``dt`` [s] between solves; a ValueError naming ``rate_hz``
        unless the rate divides the physics rate."""
        every = round(1.0 / (self.rate_hz * dt))
        if every < 1 or abs(every * self.rate_hz * dt - 1.0) > 1e-9:
            raise ValueError(f"rate_hz: {self.rate_hz:g} Hz must divide the physics rate "
                             f"({1.0 / dt:g} Hz)")
        return every


def acceleration_limit(tilt_max_deg: float, vehicle: Vehicle) -> float:
    """The horizontal acceleration the tilt limit and the rotors allow [m/s^2]."""
    g = vehicle.gravity_mps2
    thrust = 4 * vehicle.thrust_coeff * vehicle.rotor_speed_max_rad_s ** 2 / vehicle.mass_kg
    return min(g * math.tan(math.radians(tilt_max_deg)),
               math.sqrt(max(thrust * thrust - g * g, 0.0)))


def prediction_matrices(n: int, h: float) -> tuple[np.ndarray, np.ndarray]:
    """``(Sp, Sv)`` ``(n, n)``: positions and velocities at steps 1..n are ``p0 + k h v0
    + Sp a`` and ``v0 + Sv a`` for accelerations ``a_0 .. a_{n-1}`` held over each step."""
    k = np.arange(1, n + 1)[:, None]
    j = np.arange(n)[None, :]
    sp = np.where(j < k, h * h * (k - j - 0.5), 0.0)
    sv = np.where(j < k, h, 0.0)
    return sp, sv


class Mpc:
    """One drone's MPC (Python): ``solve(x, ref) -> (a_x, a_y)``, with its solve times."""

    def __init__(self, gains: MpcGains, tilt_max_deg: float, vehicle: Vehicle) -> None:
        try:
            import osqp
        except ImportError:
            raise ValueError("kind: 'mpc' needs OSQP (pip install 'ladrc-swarm[mpc]')") from None
        from scipy import sparse

        n, h = gains.horizon, 1.0 / gains.rate_hz
        self.n, self.h = n, h
        self.gains = gains
        sp, sv = prediction_matrices(n, h)
        self._sp, self._sv = sp, sv
        d = np.eye(n) - np.eye(n, k=-1)  # a_k - a_{k-1}
        hess = 2.0 * (gains.q_position * sp.T @ sp + gains.q_velocity * sv.T @ sv
                      + gains.r_accel * np.eye(n) + gains.r_delta * d.T @ d)
        big = sparse.block_diag([hess, hess], format="csc")
        angles = np.arange(OCTAGON) * (2 * math.pi / OCTAGON)
        rows = [sparse.hstack([math.cos(a) * sparse.eye(n), math.sin(a) * sparse.eye(n)])
                for a in angles]
        cons = sparse.vstack(rows, format="csc")
        a_max = acceleration_limit(tilt_max_deg, vehicle) * math.cos(math.pi / OCTAGON)
        self._solver = osqp.OSQP()
        self._solver.setup(P=sparse.triu(big, format="csc"), q=np.zeros(2 * n), A=cons,
                           l=np.full(OCTAGON * n, -np.inf), u=np.full(OCTAGON * n, a_max),
                           verbose=False, warm_starting=True, polishing=False,
                           eps_abs=1e-6, eps_rel=1e-6, max_iter=4000)
        self._last = np.zeros(2)  # the command of the previous solve
        self.plan = np.zeros(2 * gains.horizon)  # the last solution
        self.solve_s: list[float] = []  # wall time of each solve [s]
        self.failures = 0  # solves OSQP did not finish (the last command was kept)

    def _linear_term(self, x: np.ndarray, ref: np.ndarray, axis: int) -> np.ndarray:
        g, n, h = self.gains, self.n, self.h
        tau = h * np.arange(1, n + 1)
        r = ref[axis] + ref[3 + axis] * tau + 0.5 * ref[6 + axis] * tau * tau
        vr = ref[3 + axis] + ref[6 + axis] * tau
        p_free = x[axis] + tau * x[3 + axis]
        v_free = np.full(n, x[3 + axis])
        e1 = np.zeros(n)
        e1[0] = self._last[axis]
        return 2.0 * (g.q_position * self._sp.T @ (p_free - r)
                      + g.q_velocity * self._sv.T @ (v_free - vr)
                      - g.r_accel * ref[6 + axis] * np.ones(n) - g.r_delta * e1)

    def solve(self, x: np.ndarray, ref: np.ndarray) -> tuple[float, float]:
        """The horizontal acceleration command for state ``x (12,)`` and reference row
        ``ref (10,)`` [m/s^2]."""
        q = np.concatenate([self._linear_term(x, ref, 0), self._linear_term(x, ref, 1)])
        t0 = time.perf_counter()
        self._solver.update(q=q)
        res = self._solver.solve(raise_error=False)
        self.solve_s.append(time.perf_counter() - t0)
        if res.info.status_val not in (1, 2):  # solved, solved inaccurately
            self.failures += 1
            return float(self._last[0]), float(self._last[1])
        self.plan = res.x  # (a_x over the horizon, then a_y)
        self._last = np.array([res.x[0], res.x[self.n]])
        return float(self._last[0]), float(self._last[1])

    def stats(self) -> dict:
        """Its solve times [us] (median, p99, max, count) and failed solves."""
        s = np.asarray(self.solve_s) * 1e6
        if s.size == 0:
            return {"solve_us": None, "failures": self.failures}
        return {"solve_us": {"median": float(np.median(s)), "p99": float(np.quantile(s, 0.99)),
                             "max": float(s.max()), "count": int(s.size)},
                "failures": self.failures}


def pack_mpc(gains: MpcGains, vehicle: Vehicle, dt: float, g: np.ndarray) -> None:
    """Write the kind's own gains into ``g``: the samples between solves."""
    g[..., G_MPC_EVERY] = gains.samples_per_solve(dt)


def init_mpc(x0: np.ndarray, g: np.ndarray, c: np.ndarray) -> None:
    """Start the kind's own state: solve at the first sample, no command held."""
    c[..., S_MPC_WAIT] = 0.0
    c[..., S_MPC_ACC:S_MPC_ACC + 2] = 0.0
