"""Sliding mode control with a boundary layer on the four inner channels.

Each inner channel (altitude, pitch, roll, yaw) is second order in the paper's model
(:mod:`swarm.model.dynamics`)::

    y'' = F(x) + b u + d

with ``F`` and ``b`` the model's known terms, the same ones the compensated PD cancels
(:func:`swarm.control.cascade._pd_inner`), and ``d`` what the model does not know (wind,
quadratic drag, a parameter error, an external torque):

- altitude ``z``, ``u1``: ``b = cos(theta) cos(phi) / m``, ``F = -g - K6/m z'``;
- pitch ``theta``, ``u2``: ``b = 1/Ix``,
  ``F = (Iy - Iz)/Ix phi' psi' + Ir/Ix phi' w_sum - l K1/Ix theta'``;
- roll ``phi``, ``u3``: ``b = 1/Iy``,
  ``F = (Iz - Ix)/Iy theta' psi' - Ir/Iy theta' w_sum - l K2/Iy phi'``;
- yaw ``psi``, ``u4``: ``b = 1/Iz``, ``F = (Ix - Iy)/Iz phi' theta' - l K3/Iz psi'``.

``w_sum`` is the signed rotor-speed sum of the previous sample (``c[S_WSUM]``, what the
rotors are turning at now); ``cos(theta) cos(phi)`` is floored at 0.1, as in the PD.
The drag uses the measured velocity (the wind is unknown: it is part of ``d``).

The law, per channel, with the tracking error ``e = r - y``::

    s = e' + lambda e                                        (the sliding surface)
    u = (r'' + lambda e' - F + k sat(s / phi_b) + eta s) / b,   sat(v) = min(max(v, -1), 1)

so that, exactly, ``s' = e'' + lambda e' = -k sat(s / phi_b) - eta s - d``.

Reaching condition: outside the boundary layer (``|s| > phi_b``) and with ``|d| <= D``::

    s s' = -k |s| - eta s^2 - d s <= -(k - D) |s| - eta s^2 <= -(k - D) |s|

so for ``k > D`` the layer ``|s| <= phi_b`` is reached within ``|s0| / (k - D)`` (exactly
``(|s0| - phi_b) / (k - D)`` for ``eta = 0`` and a ``d`` that opposes), and it is never
left: on its edge ``s s' < 0``. Inside it the law is linear: ``s' = -(k/phi_b + eta) s - d``
settles at ``s = -d / (k/phi_b + eta)`` and then ``e' = -lambda e + s`` at
``e = s / lambda``: the boundary layer trades the switching law's exact zero error for
no chattering. With ``d = 0`` the closed loop's poles are ``-lambda`` and
``-(k/phi_b + eta)``.

References: altitude uses ``r, r', r''`` of the trajectory (``tgt[T_Z]``, ``tgt[T_DZ]``,
``tgt[T_DDZ]``). For the angles ``theta_d' = theta_d'' = 0`` (and for ``phi_d``,
``psi_d``), as the LADRC and PD inner loops do: the outer loop's tilt commands have no
known derivative, and a numerical one would kick at every step of the outer loop's
limit. The yaw error is not wrapped (as in the other kinds).

Discretisation: the law is evaluated once per sample on the measured state and its
input held (zero-order hold) over the sample. :func:`pack_smc` refuses gains whose
fastest closed-loop pole ``max(lambda, k/phi_b + eta)`` reaches ``1/dt``: inside the
layer the sampled ``s`` then follows ``s[n+1] ~ (1 - (k/phi_b + eta) dt) s[n]``, which
alternates in sign (chatters) once that factor is negative.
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
from swarm.model.dynamics import (
    P_ARM,
    P_G,
    P_IR,
    P_IX,
    P_IY,
    P_IZ,
    P_K1,
    P_K2,
    P_K3,
    P_K6,
    P_MASS,
    Vehicle,
)
from swarm.ranges import check_ranges, spec

# Gains from G_X: three channel groups (altitude; pitch and roll; yaw) of four values.
O_LAMBDA, O_K, O_LAYER, O_ETA = range(4)  # offsets within a group
GROUP = 4
G_SMC_Z = G_X  # altitude
G_SMC_TILT = G_X + GROUP  # pitch and roll
G_SMC_PSI = G_X + 2 * GROUP  # yaw
G_SMC_END = G_X + 3 * GROUP
# State from S_X: the last sample's sliding variable s per channel (z, theta, phi, psi),
# a diagnostic (the law itself keeps no state); NaN before the first sample.
S_SMC_S = S_X
S_SMC_END = S_X + 4
assert G_SMC_END <= N_GAINS and S_SMC_END <= N_CSTATE


@dataclass(frozen=True)
class SmcGains:
    """Sliding mode gains per channel group: altitude, tilt (pitch and roll), yaw.

    Defaults: the surfaces' slopes ``lambda`` sit near the other kinds' bandwidths
    (altitude 3 1/s as the paper's LADRC 2.99 rad/s; tilt 20 1/s, about 6 times the
    outer loop's fastest pole 3.6 rad/s; yaw 10 1/s), the layer's linear gain
    ``k/phi_b + eta`` faster (8, 30, 15 1/s: the second pole of each channel). ``k``
    covers a model error of about 25 % of g in altitude, 0.06 N m of torque on tilt
    (30 % of the differential torque the rotors have at hover) and 0.006 N m on yaw
    (24 % of its authority at hover). ``eta`` makes a large ``s``
    (the 5 m climb starts at ``s = 15 m/s``) decay exponentially, not at the rate ``k``.
    """

    lambda_z: float = spec(3.0, lo=1e-2, hi=1e3, unit="1/s",  # [1/s]
                           doc="altitude sliding surface slope (s = e' + lambda e)")
    k_z: float = spec(2.5, lo=1e-3, hi=1e3, unit="m/s^2",  # [m/s^2]
                      doc="altitude switching gain (the disturbance it rejects)")
    layer_z: float = spec(0.5, lo=1e-4, hi=1e3, unit="m/s",  # [m/s]
                          doc="altitude boundary layer half-width phi_b")
    eta_z: float = spec(3.0, lo=0.0, hi=1e3, unit="1/s",  # [1/s]
                        doc="altitude proportional reaching gain")
    lambda_tilt: float = spec(20.0, lo=1e-2, hi=1e3, unit="1/s",  # [1/s]
                              doc="pitch and roll sliding surface slope")
    k_tilt: float = spec(50.0, lo=1e-3, hi=1e5, unit="rad/s^2",  # [rad/s^2]
                         doc="pitch and roll switching gain")
    layer_tilt: float = spec(2.5, lo=1e-4, hi=1e3, unit="rad/s",  # [rad/s]
                             doc="pitch and roll boundary layer half-width phi_b")
    eta_tilt: float = spec(10.0, lo=0.0, hi=1e3, unit="1/s",  # [1/s]
                           doc="pitch and roll proportional reaching gain")
    lambda_psi: float = spec(10.0, lo=1e-2, hi=1e3, unit="1/s",  # [1/s]
                             doc="yaw sliding surface slope")
    k_psi: float = spec(5.0, lo=1e-3, hi=1e5, unit="rad/s^2",  # [rad/s^2]
                        doc="yaw switching gain")
    layer_psi: float = spec(0.5, lo=1e-4, hi=1e3, unit="rad/s",  # [rad/s]
                            doc="yaw boundary layer half-width phi_b")
    eta_psi: float = spec(5.0, lo=0.0, hi=1e3, unit="1/s",  # [1/s]
                          doc="yaw proportional reaching gain")

    def __post_init__(self) -> None:
        check_ranges(self)  # (every range starts above 0, the eta_ reaching gains' at 0)

    def groups(self) -> tuple[tuple[str, tuple[float, float, float, float]], ...]:
        """``(suffix, (lambda, k, phi_b, eta))`` per group, in slot order."""
        return tuple((n, (getattr(self, f"lambda_{n}"), getattr(self, f"k_{n}"),
                          getattr(self, f"layer_{n}"), getattr(self, f"eta_{n}")))
                     for n in ("z", "tilt", "psi"))


def pack_smc(gains: SmcGains, vehicle: Vehicle, dt: float, g: np.ndarray) -> None:
    """Write the gains into ``g[G_SMC_Z:G_SMC_END]`` of a packed gain vector ``g
    (N_GAINS,)``.

    Raises:
        ValueError: a group's fastest closed-loop pole ``max(lambda, k/phi_b + eta)``
            is ``>= 1/dt`` (the sampled law would chatter; see the module docstring).
    """
    del vehicle  # (the law reads the model from the packed vehicle at run time)
    for (name, (lam, k, layer, eta)), base in zip(
            gains.groups(), (G_SMC_Z, G_SMC_TILT, G_SMC_PSI), strict=True):
        fastest = max(lam, k / layer + eta)
        if fastest * dt >= 1.0:
            raise ValueError(f"layer_{name}: the fastest pole max(lambda_{name}, k_{name}/"
                             f"layer_{name} + eta_{name}) = {fastest:g} 1/s must be < 1/dt "
                             f"= {1.0 / dt:g} 1/s")
        g[base + O_LAMBDA], g[base + O_K] = lam, k
        g[base + O_LAYER], g[base + O_ETA] = layer, eta


def init_smc(x0: np.ndarray, g: np.ndarray, c: np.ndarray) -> None:
    """Initialise ``c[..., S_SMC_S:S_SMC_END]`` (``c (..., N_CSTATE)``) for drones at rest at
    ``x0 (..., 12)``: no sliding variable yet (NaN). The law itself has no state."""
    del x0
    c[..., S_SMC_S:S_SMC_END] = np.nan


@numba.njit(cache=True, error_model="numpy")
def known_terms_kernel(x: np.ndarray, wsum: float, p: np.ndarray
                       ) -> tuple[float, float, float, float, float, float, float, float]:
    """The model's known terms of the four inner channels at state ``x (12,)``, signed
    rotor-speed sum ``wsum`` [rad/s] and packed vehicle ``p``: ``(F_z, F_theta, F_phi,
    F_psi, b_z, b_theta, b_phi, b_psi)`` (the module docstring's table; ``F`` in
    [m/s^2] or [rad/s^2], ``b`` in [1/kg] or [1/(kg m^2)])."""
    m, l_arm = p[P_MASS], p[P_ARM]
    ix, iy, iz, ir = p[P_IX], p[P_IY], p[P_IZ], p[P_IR]
    dth, dph, dps = x[X_DTHETA], x[X_DPHI], x[X_DPSI]
    cc = max(math.cos(x[X_THETA]) * math.cos(x[X_PHI]), 0.1)
    return (-p[P_G] - p[P_K6] / m * x[X_VZ],
            (iy - iz) / ix * dph * dps + ir / ix * dph * wsum - l_arm * p[P_K1] / ix * dth,
            (iz - ix) / iy * dth * dps - ir / iy * dth * wsum - l_arm * p[P_K2] / iy * dph,
            (ix - iy) / iz * dph * dth - l_arm * p[P_K3] / iz * dps,
            cc / m, 1.0 / ix, 1.0 / iy, 1.0 / iz)


@numba.njit(cache=True, error_model="numpy")
def sliding_law_kernel(e: float, de: float, rdd: float, f: float, b: float, g: np.ndarray,
                       base: int) -> tuple[float, float, float]:
    """One channel's law with the gains of the group at ``g[base:base + 4]``: returns
    ``(u, s, a)``, ``a = F + b u`` the acceleration it commands."""
    lam, k, layer, eta = g[base + O_LAMBDA], g[base + O_K], g[base + O_LAYER], g[base + O_ETA]
    s = de + lam * e
    sat = min(max(s / layer, -1.0), 1.0)
    a = rdd + lam * de + k * sat + eta * s
    return (a - f) / b, s, a


@numba.njit(cache=True, error_model="numpy")
def smc_inner(x: np.ndarray, ref: np.ndarray, tgt: np.ndarray, c: np.ndarray, g: np.ndarray,
              p: np.ndarray, dt: float, d_out: np.ndarray) -> tuple[float, float, float, float]:
    """The sliding mode inner loops for one drone at one sample: ``u1 .. u4``.

    Args:
        x: measured state ``(12,)``; ref: the reference row ``(N_REF,)`` (unused: the
            target holds what the law needs); tgt: the inner loops' target ``(TARGET,)``.
        c: controller state ``(N_CSTATE,)``: reads ``c[S_WSUM]``, writes ``c[S_ACC + 2]``
            (the commanded vertical acceleration [m/s^2]) and ``c[S_SMC_S:S_SMC_END]``.
        g: packed gains ``(N_GAINS,)``; p: packed vehicle ``(N_PARAMS,)``.
        dt: sample time [s] (unused: the law is static).
        d_out: ``(4,)``, set to NaN (no observer).

    Returns:
        ``(u1 [N], u2, u3, u4 [N m])``.
    """
    f0, f1, f2, f3, b0, b1, b2, b3 = known_terms_kernel(x, c[S_WSUM], p)
    u1, s0, a0 = sliding_law_kernel(tgt[T_Z] - x[X_Z], tgt[T_DZ] - x[X_VZ], tgt[T_DDZ], f0, b0,
                                    g, G_SMC_Z)
    u2, s1, _ = sliding_law_kernel(tgt[T_THETA] - x[X_THETA], -x[X_DTHETA], 0.0, f1, b1, g,
                                   G_SMC_TILT)
    u3, s2, _ = sliding_law_kernel(tgt[T_PHI] - x[X_PHI], -x[X_DPHI], 0.0, f2, b2, g, G_SMC_TILT)
    u4, s3, _ = sliding_law_kernel(tgt[T_PSI] - x[X_PSI], -x[X_DPSI], 0.0, f3, b3, g, G_SMC_PSI)
    c[S_ACC + 2] = a0
    c[S_SMC_S], c[S_SMC_S + 1], c[S_SMC_S + 2], c[S_SMC_S + 3] = s0, s1, s2, s3
    for ch in range(4):
        d_out[ch] = math.nan
    return u1, u2, u3, u4
