"""Adaptive LADRC: the input gain ``b0`` of each channel estimated online.

The paper "explores adaptive LADRC, where the compensation factor b0 is updated online
via gradient descent" and says no more. This module is one reading of it.

The plant of a channel is ``y'' = f + a_known + b v`` with ``v`` the input as the model
sees it (``v = cos(theta) cos(phi) u1`` on altitude with tilt compensation, else
``v = u``), ``b`` unknown (``1/m`` or ``1/I``) and ``f`` what else the model does not
know. The LESO (:mod:`swarm.control.ladrc`) is built on ``b0``, so its third state holds
``z3 -> f + (b - b0) v``: a wrong ``b0`` shows up in ``z3`` as a part proportional to
the input.

**Why not the innovation's gradient.** The textbook reading minimises the one-step
prediction error ``J = e^2 / 2``, ``e = y - z1^-``, whose gradient in ``b0`` is
``-e dt^2 v / 2``. But the LESO drives ``e`` to zero by moving ``z3``: once it has
converged (a few ``1/wo``) the gradient is zero whatever ``b0`` is, and ``b0`` stays
where the transient left it. Since ``z3`` is the sum of the innovations
(``z3 += l3 e`` each sample, the prediction leaves it alone), the law below is that
gradient with the innovations accumulated, which does not vanish while ``b0`` is wrong.

**The law.** With ``s = z3 + b0 v`` the LESO's estimate of the input-driven
acceleration, minimise ``J(b0) = (s - b0 v)^2 / (2 v^2)`` (the part of ``z3`` that the
input explains, in units of ``b``) by a normalised gradient step of rate ``gamma``
[1/s], then clamp, then move ``z3`` so that ``s`` is unchanged::

    b0+ = clamp(b0 + gamma dt z3 / v,  lo b0_nom,  hi b0_nom)
    z3+ = z3 - (b0+ - b0) v

once per sample, after the observer's prediction (so the prediction uses the ``b0``
the law used), and only while ``|v| >= v_min`` (a tiny input says nothing about ``b``)
and the allocation applied the commanded input (no saturation: then the transient is
the rotors', not the model's). ``gamma = 0`` skips it, and the controller is plain
LADRC bit for bit.

**Convergence for a constant b.** The second line makes the adaptation invisible to the
observer: ``s``, the total it predicts with, does not move, so the LESO converges as in
plain LADRC to ``s -> b v + f``, and the first line is then
``b0+ = (1 - gamma dt) b0 + gamma dt (b + f / v)``: a first-order filter with time
constant ``1 / gamma`` toward ``b + f / v``, stable for any ``0 < gamma dt < 2``, with
no interaction with the observer's own bandwidth. (Without the second line the observer
would have to absorb every step of ``b0`` and ``gamma`` would have to stay well below
``wo``.) The law then sees ``b0 -> b``, ``z3 -> f``, and ``u = (... - z3) / b0``
inverts the true gain: the loop's gain ratio ``b / b0`` returns to 1, which is all the
adaptation buys (plain LADRC already removes the steady error with ``b / b0 != 1``;
with the ratio back at 1 its closed loop is again the designed ``wc^2 / (s + wc)^2``).

**What wind does to it.** The estimate is biased by ``f / v``: whatever the model does
not know and that is not the input's fault is attributed to ``b``. At hover
``b v = g``, so the relative bias is ``f / g``: a vertical air speed ``w_z`` gives
``f = K6 / m w_z`` (0.05 w_z m/s^2 with the paper's drag, 0.5 % of ``b`` per m/s), a
turbulent ``f`` is averaged over ``1 / gamma``. With the gravity feed-forward off, ``z3``
holds ``-g`` and the estimate would take it for a lost gain (``b0 -> 0`` at hover), so the
altitude channel's adaptation is frozen then. The attitude channels' ``z3`` holds the
inertia coupling, gyroscopic and drag torques, which are correlated with the input
during a manoeuvre, and their inputs are near zero in hover; a payload at the centre of
mass changes ``m`` by far more than ``I``. So their rate is a separate, default-off
``gamma_attitude``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from swarm.control.ladrc import correct_kernel, law_kernel, predict_kernel
from swarm.control.layout import (
    G_CH,
    G_GFF,
    G_TILTCOMP,
    G_X,
    S_ACC,
    S_X,
    T_DDZ,
    T_DZ,
    T_PHI,
    T_PSI,
    T_THETA,
    T_Z,
    X_PHI,
    X_PSI,
    X_THETA,
    X_Z,
)
from swarm.model.dynamics import P_G, Vehicle
from swarm.ranges import check_ranges, spec

# This kind's gains, g[G_X:G_X + 8].
A_GAMMA_Z = G_X  # altitude adaptation rate [1/s]
A_GAMMA_ATT = G_X + 1  # pitch, roll, yaw adaptation rate [1/s]
A_LO, A_HI = G_X + 2, G_X + 3  # bounds on b0 / b0_nominal
A_VMIN = G_X + 4  # per channel (4): the smallest |v| that updates b0 [N] or [N m]
A_END = G_X + 8

# This kind's state, c[S_X:S_X + 8].
S_B0 = S_X  # per channel (4): the b0 estimates [1/kg] or [1/(kg m^2)]
S_UCMD = S_X + 4  # per channel (4): the inputs commanded this sample [N] or [N m]
S_END = S_X + 8

SAT_REL = 1e-6  # applied differs from commanded by more than this (relative): saturated


@dataclass(frozen=True)
class AdaptiveGains:
    """The ``[controller.adaptive_ladrc]`` table: how ``b0`` adapts (the channels'
    bandwidths and nominal ``b0`` are ``[controller.ladrc]``'s)."""

    # 1/s: b0 settles in ~3 s after a payload; 10x slower than the altitude LESO (10 rad/s).
    gamma_z: float = spec(1.0, lo=0.0, hi=100.0, unit="1/s",  # [1/s]
                          doc="altitude b0 adaptation rate (0: fixed b0)")
    gamma_attitude: float = spec(0.0, lo=0.0, hi=100.0, unit="1/s",  # [1/s]
                                 doc="pitch, roll and yaw b0 adaptation rate (0: fixed; "
                                     "their z3 holds coupling torques correlated with u)")
    b0_min_ratio: float = spec(0.5, lo=0.01, hi=1.0, unit="",  # [-]
                               doc="lower bound of b0 / b0_nominal (0.5: twice the mass)")
    b0_max_ratio: float = spec(2.0, lo=1.0, hi=100.0, unit="",  # [-]
                               doc="upper bound of b0 / b0_nominal (2: half the mass)")
    min_input_fraction: float = spec(0.05, lo=0.0, hi=1.0, unit="",  # [-]
                                     doc="b0 is frozen while |v| is below this fraction "
                                         "of the channel's scale (hover thrust m g; one "
                                         "rotor's full torque l b w_max^2; yaw 2 d w_max^2)")

    def __post_init__(self) -> None:
        check_ranges(self)

    def input_floor(self, vehicle: Vehicle) -> tuple[float, float, float, float]:
        """``v_min`` per channel ``(u1 [N], u2, u3, u4 [N m])``."""
        s = vehicle.rotor_speed_max_rad_s**2
        torque = vehicle.arm_m * vehicle.thrust_coeff * s
        f = self.min_input_fraction
        return (f * vehicle.hover_thrust_n, f * torque, f * torque,
                f * 2.0 * vehicle.yaw_coeff * s)


def pack_adaptive(gains: AdaptiveGains, vehicle: Vehicle, dt: float, g: np.ndarray) -> None:
    """Write this kind's slots ``g[..., G_X:A_END]`` of packed gains ``g (..., N_GAINS)``
    (``dt`` [s] is not needed: the rates are continuous-time)."""
    g[..., A_GAMMA_Z] = gains.gamma_z
    g[..., A_GAMMA_ATT] = gains.gamma_attitude
    g[..., A_LO], g[..., A_HI] = gains.b0_min_ratio, gains.b0_max_ratio
    g[..., A_VMIN : A_VMIN + 4] = gains.input_floor(vehicle)


def init_adaptive(x0: np.ndarray, g: np.ndarray, c: np.ndarray) -> None:
    """This kind's state in ``c (..., N_CSTATE)``: each ``b0`` estimate at its nominal
    from ``g (..., N_GAINS)`` (``x0 (..., 12)`` is not needed)."""
    for ch in range(4):
        c[..., S_B0 + ch] = g[..., G_CH + 5 * ch + 1]
    c[..., S_UCMD : S_UCMD + 4] = 0.0


@numba.njit(cache=True, error_model="numpy")
def _channel(c: np.ndarray, g: np.ndarray, ch: int, y: float, r: float, rd: float,
             rdd: float, a_known: float, b0: float, d_out: np.ndarray) -> float:
    """Observer correction and law of channel ``ch`` (as the cascade's LADRC branch)."""
    o = G_CH + 5 * ch
    correct_kernel(c, 3 * ch, y, g[o + 2], g[o + 3], g[o + 4])
    d_out[ch] = c[3 * ch + 2]
    u = law_kernel(c, 3 * ch, r, rd, rdd, a_known, b0, g[o])
    c[S_UCMD + ch] = u
    return u


@numba.njit(cache=True, error_model="numpy")
def _altitude_terms(x: np.ndarray, g: np.ndarray, p: np.ndarray) -> tuple[float, float]:
    """``(tilt, a_known)``: ``v = tilt u1``, and the altitude's known acceleration."""
    tilt = math.cos(x[X_THETA]) * math.cos(x[X_PHI]) if g[G_TILTCOMP] != 0.0 else 1.0
    return tilt, (-p[P_G] if g[G_GFF] != 0.0 else 0.0)


@numba.njit(cache=True, error_model="numpy")
def adaptive_inner(x: np.ndarray, ref: np.ndarray, tgt: np.ndarray, c: np.ndarray,
                   g: np.ndarray, p: np.ndarray, dt: float,
                   d_out: np.ndarray) -> tuple[float, float, float, float]:
    """The four channels' corrections and laws with the current ``b0`` estimates.

    Args: as :func:`swarm.control.cascade.cascade_kernel`'s (``tgt (TARGET,)`` already
    written by the outer loop). Writes ``d_out (4,)`` (the ``z3``'s), ``c[S_ACC + 2]``
    and the commanded inputs ``c[S_UCMD:S_UCMD + 4]``. Returns ``(u1 [N], u2, u3,
    u4 [N m])``.
    """
    tilt, a_known_z = _altitude_terms(x, g, p)
    u1 = _channel(c, g, 0, x[X_Z], tgt[T_Z], tgt[T_DZ], tgt[T_DDZ], a_known_z,
                  c[S_B0] * tilt, d_out)
    wz = g[G_CH]  # the law's own closed loop: the vertical acceleration it commands
    c[S_ACC + 2] = wz * wz * (tgt[T_Z] - c[0]) + 2.0 * wz * (tgt[T_DZ] - c[1]) + tgt[T_DDZ]
    u2 = _channel(c, g, 1, x[X_THETA], tgt[T_THETA], 0.0, 0.0, 0.0, c[S_B0 + 1], d_out)
    u3 = _channel(c, g, 2, x[X_PHI], tgt[T_PHI], 0.0, 0.0, 0.0, c[S_B0 + 2], d_out)
    u4 = _channel(c, g, 3, x[X_PSI], tgt[T_PSI], 0.0, 0.0, 0.0, c[S_B0 + 3], d_out)
    return u1, u2, u3, u4


@numba.njit(cache=True, error_model="numpy")
def adaptive_update(x: np.ndarray, c: np.ndarray, g: np.ndarray, p: np.ndarray,
                    u_applied: np.ndarray, dt: float) -> None:
    """After allocation: the observers' predictions with the applied ``u_applied (4,)``,
    then the ``b0`` step of the module docstring on each channel that may adapt."""
    tilt, a_known_z = _altitude_terms(x, g, p)
    predict_kernel(c, 0, u_applied[0], c[S_B0] * tilt, a_known_z, dt)
    for ch in range(1, 4):
        predict_kernel(c, 3 * ch, u_applied[ch], c[S_B0 + ch], 0.0, dt)
    for ch in range(4):
        gamma = g[A_GAMMA_Z] if ch == 0 else g[A_GAMMA_ATT]
        if gamma == 0.0 or (ch == 0 and g[G_GFF] == 0.0):  # (gravity would be in z3)
            continue
        u = u_applied[ch]
        v = u * tilt if ch == 0 else u
        if abs(v) < g[A_VMIN + ch] or abs(v) == 0.0:  # tiny: says nothing about b
            continue
        if abs(u - c[S_UCMD + ch]) > SAT_REL * max(abs(u), g[A_VMIN + ch]):  # saturated
            continue
        nominal = g[G_CH + 5 * ch + 1]
        lo, hi = g[A_LO] * nominal, g[A_HI] * nominal
        if nominal < 0.0:
            lo, hi = hi, lo
        old = c[S_B0 + ch]
        new = min(max(old + gamma * dt * c[3 * ch + 2] / v, lo), hi)
        c[3 * ch + 2] -= (new - old) * v  # keep s = z3 + b0 v: invisible to the LESO
        c[S_B0 + ch] = new
