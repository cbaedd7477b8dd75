"""Backstepping on the paper's model, on the four inner channels.

Each inner channel is ``y'' = F(x) + b u + d`` with the model's known terms ``F``,
``b`` of :mod:`swarm.control.smc` (:func:`swarm.control.smc.known_terms_kernel`: the
terms the compensated PD cancels) and ``d`` what the model does not know.

Design, per channel, for the reference ``r`` (``r', r''`` its derivatives)::

    z1 = r - y                            (tracking error)
    alpha = r' + c1 z1                    (virtual control: the rate y' should have)
    z2 = alpha - y' = (r' - y') + c1 z1   (its error)
    u = (z1 + c2 z2 + r'' + c1 (r' - y') - F) / b

Lyapunov: with ``V = z1^2/2 + z2^2/2``::

    z1' = r' - y' = z2 - c1 z1
    z2' = r'' + c1 z1' - y'' = r'' + c1 (r' - y') - F - b u - d = -z1 - c2 z2 - d
    V'  = z1 z1' + z2 z2' = -c1 z1^2 + z1 z2 - z1 z2 - c2 z2^2 - d z2
        = -c1 z1^2 - c2 z2^2 - d z2

so on the nominal model (``d = 0``) ``V' = -c1 z1^2 - c2 z2^2 < 0`` for ``c1, c2 > 0``:
the origin is globally exponentially stable (``V' <= -2 min(c1, c2) V``). The ``z1``
term of ``u`` cancels the cross term ``z1 z2`` of ``V1' = -c1 z1^2 + z1 z2``; it carries
an implicit unit gain [1/s^2]. A constant ``d`` is not rejected: it leaves
``z1 = -d / (1 + c1 c2)`` (no integral action: backstepping "requires the exact model").
In the error ``e = z1`` the closed loop is ``e'' + (c1 + c2) e' + (1 + c1 c2) e = -d``;
with ``c1 = c2 = c`` its poles are ``-c +- j``.

References as in :mod:`swarm.control.smc`: altitude uses ``r, r', r''`` of the
trajectory; the angles take ``r' = r'' = 0`` (the outer loop's tilt commands have no
known derivative). The law is evaluated once per sample on the measured state, its
input held over the sample; :func:`pack_backstepping` refuses gains whose fastest
closed-loop pole reaches ``1/dt``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from swarm.control.layout import (
    G_X,
    N_CSTATE,
    N_GAINS,
    S_ACC,
    S_WSUM,
    S_X,
    T_DDZ,
    T_DZ,
    T_PHI,
    T_PSI,
    T_THETA,
    T_Z,
    X_DPHI,
    X_DPSI,
    X_DTHETA,
    X_PHI,
    X_PSI,
    X_THETA,
    X_VZ,
    X_Z,
)
from swarm.control.smc import known_terms_kernel
from swarm.model.dynamics import Vehicle
from swarm.ranges import check_ranges, spec

# Gains from G_X (swarm.control.layout): three channel groups (altitude; pitch and
# roll; yaw) of two values.
O_C1, O_C2 = range(2)  # offsets within a group
GROUP = 2
G_BS_Z = G_X  # altitude
G_BS_TILT = G_X + GROUP  # pitch and roll
G_BS_PSI = G_X + 2 * GROUP  # yaw
G_BS_END = G_X + 3 * GROUP
# State from S_X: the last sample's z1 and z2 per channel (z, theta, phi, psi), a
# diagnostic (the law itself keeps no state); NaN before the first sample.
S_BS_Z1 = S_X
S_BS_Z2 = S_X + 4
S_BS_END = S_X + 8
assert G_BS_END <= N_GAINS and S_BS_END <= N_CSTATE


@dataclass(frozen=True)
class BacksteppingGains:
    """Backstepping gains per channel group: altitude, tilt (pitch and roll), yaw.

    Defaults ``c1 = c2 = c`` put the poles at ``-c +- j``: altitude 3 (the paper's LADRC
    altitude bandwidth 2.99 rad/s), tilt 20 (about 6 times the outer loop's fastest
    pole 3.6 rad/s), yaw 10; the same speeds as :class:`swarm.control.smc.SmcGains`.
    """

    c1_z: float = spec(3.0, lo=1e-2, hi=1e3, unit="1/s",  # [1/s]
                       doc="altitude: virtual control gain (alpha = r' + c1 z1)")
    c2_z: float = spec(3.0, lo=1e-2, hi=1e3, unit="1/s",  # [1/s]
                       doc="altitude: rate error gain")
    c1_tilt: float = spec(20.0, lo=1e-2, hi=1e3, unit="1/s",  # [1/s]
                          doc="pitch and roll: virtual control gain")
    c2_tilt: float = spec(20.0, lo=1e-2, hi=1e3, unit="1/s",  # [1/s]
                          doc="pitch and roll: rate error gain")
    c1_psi: float = spec(10.0, lo=1e-2, hi=1e3, unit="1/s",  # [1/s]
                         doc="yaw: virtual control gain")
    c2_psi: float = spec(10.0, lo=1e-2, hi=1e3, unit="1/s",  # [1/s]
                         doc="yaw: rate error gain")

    def __post_init__(self) -> None:
        check_ranges(self)  # (every gain's range starts above 0)

    def groups(self) -> tuple[tuple[str, tuple[float, float]], ...]:
        """``(suffix, (c1, c2))`` per group, in slot order."""
        return tuple((n, (getattr(self, f"c1_{n}"), getattr(self, f"c2_{n}")))
                     for n in ("z", "tilt", "psi"))


def fastest_pole(c1: float, c2: float) -> float:
    """``max |s|`` over the roots of ``s^2 + (c1 + c2) s + (1 + c1 c2)`` [1/s]."""
    return float(np.max(np.abs(np.roots([1.0, c1 + c2, 1.0 + c1 * c2]))))


def pack_backstepping(gains: BacksteppingGains, vehicle: Vehicle, dt: float,
                      g: np.ndarray) -> None:
    """Write the gains into ``g[G_BS_Z:G_BS_END]`` of a packed gain vector ``g
    (N_GAINS,)``.

    Raises:
        ValueError: a group's fastest closed-loop pole is ``>= 1/dt``.
    """
    del vehicle  # (the law reads the model from the packed vehicle at run time)
    for (name, (c1, c2)), base in zip(gains.groups(), (G_BS_Z, G_BS_TILT, G_BS_PSI),
                                      strict=True):
        fastest = fastest_pole(c1, c2)
        if fastest * dt >= 1.0:
            raise ValueError(f"c2_{name}: the fastest pole {fastest:g} 1/s of c1_{name}, "
                             f"c2_{name} must be < 1/dt = {1.0 / dt:g} 1/s")
        g[base + O_C1], g[base + O_C2] = c1, c2


def init_backstepping(x0: np.ndarray, g: np.ndarray, c: np.ndarray) -> None:
    """Initialise ``c[..., S_BS_Z1:S_BS_END]`` (``c (..., N_CSTATE)``) for drones at rest
    at ``x0 (..., 12)``: no errors yet (NaN). The law itself has no state."""
    del x0
    c[..., S_BS_Z1:S_BS_END] = np.nan


@numba.njit(cache=True, error_model="numpy")
def backstepping_law_kernel(e: float, de: float, rdd: float, f: float, b: float,
                            g: np.ndarray, base: int) -> tuple[float, float, float, float]:
    """One channel's law, ``e = r - y``, ``de = r' - y'``, with the gains of the group at
    ``g[base:base + 2]``: returns ``(u, z1, z2, a)``, ``a = F + b u`` the acceleration it
    commands."""
    c1, c2 = g[base + O_C1], g[base + O_C2]
    z1 = e
    z2 = de + c1 * z1
    a = z1 + c2 * z2 + rdd + c1 * de
    return (a - f) / b, z1, z2, a


@numba.njit(cache=True, error_model="numpy")
def backstepping_inner(x: np.ndarray, ref: np.ndarray, tgt: np.ndarray, c: np.ndarray,
                       g: np.ndarray, p: np.ndarray, dt: float, d_out: np.ndarray
                       ) -> tuple[float, float, float, float]:
    """The backstepping inner loops for one drone at one sample: ``u1 .. u4``.

    Args:
        x: measured state ``(12,)``; ref: the reference row ``(N_REF,)`` (unused: the
            target holds what the law needs); tgt: the inner loops' target ``(TARGET,)``.
        c: controller state ``(N_CSTATE,)``: reads ``c[S_WSUM]``, writes ``c[S_ACC + 2]``
            (the commanded vertical acceleration [m/s^2]) and ``c[S_BS_Z1:S_BS_END]``.
        g: packed gains ``(N_GAINS,)``; p: packed vehicle ``(N_PARAMS,)``.
        dt: sample time [s] (unused: the law is static).
        d_out: ``(4,)``, set to NaN (no observer).

    Returns:
        ``(u1 [N], u2, u3, u4 [N m])``.
    """
    f0, f1, f2, f3, b0, b1, b2, b3 = known_terms_kernel(x, c[S_WSUM], p)
    u1, e0, v0, a0 = backstepping_law_kernel(tgt[T_Z] - x[X_Z], tgt[T_DZ] - x[X_VZ], tgt[T_DDZ],
                                             f0, b0, g, G_BS_Z)
    u2, e1, v1, _ = backstepping_law_kernel(tgt[T_THETA] - x[X_THETA], -x[X_DTHETA], 0.0, f1, b1, g,
                                            G_BS_TILT)
    u3, e2, v2, _ = backstepping_law_kernel(tgt[T_PHI] - x[X_PHI], -x[X_DPHI], 0.0, f2, b2, g,
                                            G_BS_TILT)
    u4, e3, v3, _ = backstepping_law_kernel(tgt[T_PSI] - x[X_PSI], -x[X_DPSI], 0.0, f3, b3, g,
                                            G_BS_PSI)
    c[S_ACC + 2] = a0
    c[S_BS_Z1], c[S_BS_Z1 + 1], c[S_BS_Z1 + 2], c[S_BS_Z1 + 3] = e0, e1, e2, e3
    c[S_BS_Z2], c[S_BS_Z2 + 1], c[S_BS_Z2 + 2], c[S_BS_Z2 + 3] = v0, v1, v2, v3
    for ch in range(4):
        d_out[ch] = math.nan
    return u1, u2, u3, u4
