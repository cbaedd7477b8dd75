"""The paper's Newton-Euler quadrotor model, the rotor mixer, saturation and RK4.

Frames and conventions (stated once, used everywhere):

- Inertial frame x, y horizontal, z up; gravity is ``-g`` along z.
- State per drone, shape ``(..., 12)``::

      [x, y, z, vx, vy, vz, theta, phi, psi, p_theta, p_phi, p_psi]

  with the paper's naming: ``theta`` pitch, ``phi`` roll, ``psi`` yaw [rad] and
  ``p_*`` their time derivatives [rad/s].
- Equations of motion, exactly as printed in the paper (``I_1, I_2, I_3`` read as
  ``I_x, I_y, I_z``; ``omega_sum = -w1 + w2 - w3 + w4`` is the signed rotor-speed sum
  of the gyroscopic term)::

      theta'' = (Iy - Iz)/Ix phi' psi' + Ir/Ix phi' omega_sum + u2/Ix - l K1/Ix theta'
      phi''   = (Iz - Ix)/Iy theta' psi' - Ir/Iy theta' omega_sum + u3/Iy - l K2/Iy phi'
      psi''   = (Ix - Iy)/Iz phi' theta' + u4/Iz - l K3/Iz psi'
      x''     = u1/m (s_theta c_phi c_psi + s_phi s_psi) - K4/m (x' - w_x) + a_x
      y''     = u1/m (s_theta c_phi s_psi - s_phi c_psi) - K5/m (y' - w_y) + a_y
      z''     = u1/m c_theta c_phi - g - K6/m (z' - w_z) + a_z

  Two extensions, both zero in the paper's test: the drag acts on the air-relative
  velocity ``v - w`` (``w`` the wind's air velocity), plus an optional quadratic drag
  ``-0.5 rho C_d A |v - w| (v - w) / m``; ``a`` is a direct external acceleration
  (the paper's test signal ``d(t)``).
- Mixer: ``u1 = b sum w_i^2``, ``u2 = l b (w4^2 - w2^2)``, ``u3 = l b (w3^2 - w1^2)``,
  ``u4 = d (-w1^2 + w2^2 - w3^2 + w4^2)``.

Everything is a pure function. The numba kernels work on one drone; the public
wrappers accept any leading batch shape. The same kernels run inside the simulator's
JIT loop, so there is exactly one implementation of the model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from swarm.ranges import check_ranges, spec

# Indices into the packed per-drone parameter vector (see Vehicle.packed).
P_MASS, P_ARM, P_IX, P_IY, P_IZ, P_IR = 0, 1, 2, 3, 4, 5
P_K1, P_K2, P_K3, P_K4, P_K5, P_K6 = 6, 7, 8, 9, 10, 11
P_B, P_D, P_WMAX, P_G, P_QDRAG = 12, 13, 14, 15, 16
N_PARAMS = 17
N_STATE = 12  # a drone's state: the layout of the module docstring


@dataclass(frozen=True)
class Vehicle:
    """Physical parameters of one quadrotor (the paper's values by default)."""

    # Ranges: from a 10 g micro quadrotor to a 25 kg one, with margin (see swarm.ranges).
    mass_kg: float = spec(0.2, lo=0.01, hi=50.0, unit="kg",  # m [kg]
                          doc="m, the whole vehicle's mass")
    arm_m: float = spec(0.2, lo=0.01, hi=5.0, unit="m",  # l [m]
                        doc="l, centre to rotor axis")
    inertia_kg_m2: tuple[float, float, float] = spec(  # Ix, Iy, Iz [kg m^2]
        (1.25e-3, 1.25e-3, 1.25e-3), lo=1e-7, hi=100.0, unit="kg m^2",
        doc="Ix, Iy, Iz, the body's principal moments of inertia")
    # I_r is not given in the paper: a 5-inch propeller + rotor bell is about 6e-6 kg m^2.
    rotor_inertia_kg_m2: float = spec(6.0e-6, lo=0.0, hi=0.1, unit="kg m^2",  # I_r [kg m^2]
                                      doc="I_r, one rotor's inertia (gyroscopic term)")
    # Real linear drag is 0.01 to 0.5; 10 N s/m on 10 g is already a 1 ms time constant.
    drag: tuple[float, float, float, float, float, float] = spec(  # K1..K6 [N s/m]
        (0.01,) * 6, lo=0.0, hi=10.0, unit="N s/m",
        doc="K1..K6, linear drag: K1..K3 on the body rates, K4..K6 on the air-relative "
            "velocity")
    thrust_coeff: float = spec(1.5e-5, lo=1e-9, hi=1e-3, unit="N s^2",  # b [N s^2]
                               doc="b, thrust per squared rotor speed")
    yaw_coeff: float = spec(2.0e-7, lo=1e-12, hi=1e-4, unit="N m s^2",  # d [N m s^2]
                            doc="d, drag torque per squared rotor speed")
    # Not given in the paper: 260 rad/s gives a thrust-to-weight ratio of about 2.07.
    rotor_speed_max_rad_s: float = spec(260.0, lo=10.0, hi=1e4, unit="rad/s",  # [rad/s]
                                        doc="rotor speed limit (about 95 000 rpm at most)")
    gravity_mps2: float = spec(9.81, lo=0.0, hi=30.0, unit="m/s^2",  # g [m/s^2]
                               doc="g (Jupiter's 24.8 fits)")
    quadratic_drag_area_m2: float = spec(0.0, lo=0.0, hi=2.0, unit="m^2",  # C_d A [m^2]
                                         doc="C_d A of the quadratic drag, 0 = linear drag "
                                             "only")
    air_density_kg_m3: float = spec(1.225, lo=0.01, hi=2.0, unit="kg/m^3",  # rho [kg/m^3]
                                    doc="rho, for the quadratic drag (Mars' 0.02 fits)")

    def __post_init__(self) -> None:
        # Ranges (every lower bound is >= 0) before the cross-field check: an arm of
        # 1e9 m is named as such.
        check_ranges(self)
        if self.max_thrust_n <= self.hover_thrust_n:
            raise ValueError(
                f"rotor_speed_max_rad_s: {self.rotor_speed_max_rad_s} rad/s cannot lift "
                f"the vehicle (hover needs {self.hover_rotor_speed_rad_s:.1f} rad/s)"
            )

    @property
    def hover_thrust_n(self) -> float:
        """Total thrust that balances gravity, ``m g`` [N]."""
        return self.mass_kg * self.gravity_mps2

    @property
    def hover_rotor_speed_rad_s(self) -> float:
        """Rotor speed at hover, ``sqrt(m g / (4 b))`` [rad/s]."""
        return math.sqrt(self.hover_thrust_n / (4.0 * self.thrust_coeff))

    @property
    def max_thrust_n(self) -> float:
        """All four rotors at their limit [N]."""
        return 4.0 * self.thrust_coeff * self.rotor_speed_max_rad_s**2

    @property
    def packed(self) -> np.ndarray:
        """Parameters as the ``(N_PARAMS,)`` float64 vector the kernels read."""
        p = np.zeros(N_PARAMS)
        p[P_MASS], p[P_ARM] = self.mass_kg, self.arm_m
        p[P_IX], p[P_IY], p[P_IZ] = self.inertia_kg_m2
        p[P_IR] = self.rotor_inertia_kg_m2
        p[P_K1 : P_K6 + 1] = self.drag
        p[P_B], p[P_D] = self.thrust_coeff, self.yaw_coeff
        p[P_WMAX], p[P_G] = self.rotor_speed_max_rad_s, self.gravity_mps2
        p[P_QDRAG] = 0.5 * self.air_density_kg_m3 * self.quadratic_drag_area_m2
        return p


# --------------------------------------------------------------------------- kernels


@numba.njit(cache=True, error_model="numpy")
def mix_kernel(w: np.ndarray, p: np.ndarray) -> tuple[float, float, float, float, float]:
    """Rotor speeds ``w (4,)`` -> ``(u1, u2, u3, u4, omega_sum)``."""
    s1, s2, s3, s4 = w[0] * w[0], w[1] * w[1], w[2] * w[2], w[3] * w[3]
    b, lb, d = p[P_B], p[P_ARM] * p[P_B], p[P_D]
    return (b * (s1 + s2 + s3 + s4), lb * (s4 - s2), lb * (s3 - s1),
            d * (-s1 + s2 - s3 + s4), -w[0] + w[1] - w[2] + w[3])


@numba.njit(cache=True, error_model="numpy")
def _largest_fraction(s0: tuple, d: tuple, s_max: float) -> float:
    """Largest ``k`` in ``[0, 1]`` with ``0 <= s0[i] + k d[i] <= s_max`` for every rotor."""
    k = 1.0
    for i in range(4):
        if d[i] > 0.0:
            k = min(k, (s_max - s0[i]) / d[i])
        elif d[i] < 0.0:
            k = min(k, s0[i] / -d[i])
    return max(k, 0.0)


@numba.njit(cache=True, error_model="numpy")
def allocate_kernel(u1: float, u2: float, u3: float, u4: float, p: np.ndarray,
                    w_out: np.ndarray) -> int:
    """Attitude-first allocation of ``(u1..u4)`` to rotor speeds within ``[0, w_max]``.

    The exact inverse of the mixer when every rotor can deliver it. Otherwise roll and
    pitch come first: the collective thrust (clamped to what the rotors give) moves as
    little as it must for the roll/pitch torques to fit, and only torques wider than the
    rotors' whole range are scaled down (together, keeping their direction); then yaw
    with what room is left. A thrust-first order leaves no attitude authority at all
    while the climb saturates every rotor, and a drone that starts tilted or off its
    slot then flips. Returns a bit mask: 1 thrust changed, 2 roll/pitch scaled, 4 yaw
    scaled.
    """
    b, lb, d = p[P_B], p[P_ARM] * p[P_B], p[P_D]
    s_max = p[P_WMAX] * p[P_WMAX]
    flags = 0
    total = u1 / b  # sum of squared speeds
    if total < 0.0:
        total, flags = 0.0, flags | 1
    elif total > 4.0 * s_max:
        total, flags = 4.0 * s_max, flags | 1
    base = 0.25 * total
    # Differential parts from the exact inverse of the mixer.
    rp_b, rp_c = u2 / lb, u3 / lb  # s4 - s2, s3 - s1
    yaw = u4 / d  # -s1 + s2 - s3 + s4
    drp = (-0.5 * rp_c, -0.5 * rp_b, 0.5 * rp_c, 0.5 * rp_b)
    dyw = (-0.25 * yaw, 0.25 * yaw, -0.25 * yaw, 0.25 * yaw)
    fits = True  # the exact inverse, if every rotor can deliver it
    for i in range(4):
        s = base + drp[i] + dyw[i]
        fits = fits and -1e-12 * s_max <= s <= (1.0 + 1e-12) * s_max  # round-off
    if fits:
        for i in range(4):
            w_out[i] = math.sqrt(min(max(base + drp[i] + dyw[i], 0.0), s_max))
        return flags
    # Roll/pitch first: move the collective (the thrust gives way) so that the torques
    # fit; only torques wider than the rotors' whole range are scaled down.
    lo = min(drp[0], drp[1], drp[2], drp[3])
    hi = max(drp[0], drp[1], drp[2], drp[3])
    if hi - lo <= s_max:
        alpha = 1.0
        fitted = min(max(base, -lo), s_max - hi)
    else:
        alpha = s_max / (hi - lo)
        fitted = -alpha * lo
        flags |= 2
    if abs(fitted - base) > 1e-12 * s_max:  # (not round-off)
        flags |= 1
    base = fitted
    after_rp = (base + alpha * drp[0], base + alpha * drp[1], base + alpha * drp[2],
                base + alpha * drp[3])
    beta = _largest_fraction(after_rp, dyw, s_max)
    if beta < 1.0:
        flags |= 4
    for i in range(4):
        s = base + alpha * drp[i] + beta * dyw[i]
        w_out[i] = math.sqrt(min(max(s, 0.0), s_max))
    return flags


@numba.njit(cache=True, error_model="numpy")
def derivative_kernel(x: np.ndarray, u1: float, u2: float, u3: float, u4: float,
                      wsum: float, p: np.ndarray, wind: np.ndarray, accel: np.ndarray,
                      out: np.ndarray) -> None:
    """``out (12,) = dx/dt`` for one drone at state ``x (12,)`` (the paper's equations)."""
    m, l_arm = p[P_MASS], p[P_ARM]
    ix, iy, iz, ir = p[P_IX], p[P_IY], p[P_IZ], p[P_IR]
    th, ph, ps = x[6], x[7], x[8]
    dth, dph, dps = x[9], x[10], x[11]
    sth, cth = math.sin(th), math.cos(th)
    sph, cph = math.sin(ph), math.cos(ph)
    sps, cps = math.sin(ps), math.cos(ps)
    rx, ry, rz = x[3] - wind[0], x[4] - wind[1], x[5] - wind[2]
    q = p[P_QDRAG] * math.sqrt(rx * rx + ry * ry + rz * rz) / m
    t_m = u1 / m
    out[0], out[1], out[2] = x[3], x[4], x[5]
    out[3] = t_m * (sth * cph * cps + sph * sps) - p[P_K4] / m * rx - q * rx + accel[0]
    out[4] = t_m * (sth * cph * sps - sph * cps) - p[P_K5] / m * ry - q * ry + accel[1]
    out[5] = t_m * cth * cph - p[P_G] - p[P_K6] / m * rz - q * rz + accel[2]
    out[6], out[7], out[8] = dth, dph, dps
    out[9] = ((iy - iz) / ix * dph * dps + ir / ix * dph * wsum + u2 / ix
              - l_arm * p[P_K1] / ix * dth)
    out[10] = ((iz - ix) / iy * dth * dps - ir / iy * dth * wsum + u3 / iy
               - l_arm * p[P_K2] / iy * dph)
    out[11] = (ix - iy) / iz * dph * dth + u4 / iz - l_arm * p[P_K3] / iz * dps


@numba.njit(cache=True, error_model="numpy")
def rk4_kernel(x: np.ndarray, w: np.ndarray, p: np.ndarray, wind: np.ndarray,
               accel: np.ndarray, dt: float, work: np.ndarray) -> None:
    """Advance ``x (12,)`` in place by one RK4 step, rotor speeds and wind held.

    ``work`` is a ``(5, N_STATE)`` scratch array (no allocation on the hot path).
    """
    u1, u2, u3, u4, wsum = mix_kernel(w, p)
    k1, k2, k3, k4, xs = work[0], work[1], work[2], work[3], work[4]
    derivative_kernel(x, u1, u2, u3, u4, wsum, p, wind, accel, k1)
    for i in range(12):
        xs[i] = x[i] + 0.5 * dt * k1[i]
    derivative_kernel(xs, u1, u2, u3, u4, wsum, p, wind, accel, k2)
    for i in range(12):
        xs[i] = x[i] + 0.5 * dt * k2[i]
    derivative_kernel(xs, u1, u2, u3, u4, wsum, p, wind, accel, k3)
    for i in range(12):
        xs[i] = x[i] + dt * k3[i]
    derivative_kernel(xs, u1, u2, u3, u4, wsum, p, wind, accel, k4)
    for i in range(12):
        x[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


@numba.njit(cache=True, error_model="numpy")
def _derivatives_batch(x, w, p, wind, accel, out):
    for n in range(x.shape[0]):
        u1, u2, u3, u4, wsum = mix_kernel(w[n], p[n])
        derivative_kernel(x[n], u1, u2, u3, u4, wsum, p[n], wind[n], accel[n], out[n])


@numba.njit(cache=True, error_model="numpy")
def _rk4_batch(x, w, p, wind, accel, dt):
    work = np.empty((5, N_STATE))
    for n in range(x.shape[0]):
        rk4_kernel(x[n], w[n], p[n], wind[n], accel[n], dt, work)


@numba.njit(cache=True, error_model="numpy")
def _mix_batch(w, p, out):
    for n in range(w.shape[0]):
        out[n, 0], out[n, 1], out[n, 2], out[n, 3], _ = mix_kernel(w[n], p[n])


@numba.njit(cache=True, error_model="numpy")
def _allocate_batch(u, p, w_out, flags):
    for n in range(u.shape[0]):
        flags[n] = allocate_kernel(u[n, 0], u[n, 1], u[n, 2], u[n, 3], p[n], w_out[n])


# ------------------------------------------------------------------- batch wrappers


def _rows(a: np.ndarray | float, batch: tuple[int, ...], width: int) -> np.ndarray:
    """Broadcast ``a`` to ``batch + (width,)`` and flatten to ``(B, width)`` float64."""
    return np.ascontiguousarray(
        np.broadcast_to(np.asarray(a, dtype=np.float64), (*batch, width))
    ).reshape(-1, width)


def _params(vehicle: Vehicle | np.ndarray, batch: tuple[int, ...]) -> np.ndarray:
    packed = vehicle.packed if isinstance(vehicle, Vehicle) else vehicle
    return _rows(packed, batch, N_PARAMS)


def quat_wxyz_from_euler(theta: np.ndarray, phi: np.ndarray, psi: np.ndarray) -> np.ndarray:
    """Quaternion of the ZYX Euler attitude ``R = Rz(psi) Ry(theta) Rx(phi)``.

    Args:
        theta: (...) pitch [rad].
        phi: (...) roll [rad].
        psi: (...) yaw [rad].

    Returns:
        (..., 4) unit quaternions ``(w, x, y, z)``, the product ``qz(psi) qy(theta) qx(phi)``.
    """
    half = 0.5 * np.asarray(np.broadcast_arrays(theta, phi, psi), dtype=np.float64)
    (ct, cf, cp), (st, sf, sp) = np.cos(half), np.sin(half)
    cpct, spst, cpst, spct = cp * ct, sp * st, cp * st, sp * ct
    return np.stack([cpct * cf + spst * sf, cpct * sf - spst * cf,
                     cpst * cf + spct * sf, spct * cf - cpst * sf], axis=-1)


def derivatives(x: np.ndarray, rotor_speed: np.ndarray, vehicle: Vehicle | np.ndarray,
                wind: np.ndarray | float = 0.0, accel: np.ndarray | float = 0.0) -> np.ndarray:
    """Time derivative of the state.

    Args:
        x: states ``(..., 12)``.
        rotor_speed: rotor speeds ``(..., 4)`` [rad/s], broadcast against ``x``.
        vehicle: parameters, or packed parameters ``(..., N_PARAMS)``.
        wind: air velocity at each drone ``(..., 3)`` [m/s].
        accel: direct external acceleration ``(..., 3)`` [m/s^2].

    Returns:
        ``dx/dt`` with the shape of ``x``.
    """
    x = np.asarray(x, dtype=np.float64)
    batch = x.shape[:-1]
    out = np.empty((int(np.prod(batch)), 12))
    _derivatives_batch(_rows(x, batch, 12), _rows(rotor_speed, batch, 4),
                       _params(vehicle, batch), _rows(wind, batch, 3),
                       _rows(accel, batch, 3), out)
    return out.reshape(x.shape)


def rk4_step(x: np.ndarray, rotor_speed: np.ndarray, vehicle: Vehicle | np.ndarray,
             dt: float, wind: np.ndarray | float = 0.0,
             accel: np.ndarray | float = 0.0) -> np.ndarray:
    """One fixed RK4 step of ``dt`` [s] with rotor speeds and wind held; shapes as
    :func:`derivatives`. Returns the new states (the input is not modified)."""
    x = np.asarray(x, dtype=np.float64)
    batch = x.shape[:-1]
    xs = _rows(x, batch, 12).copy()
    _rk4_batch(xs, _rows(rotor_speed, batch, 4), _params(vehicle, batch),
               _rows(wind, batch, 3), _rows(accel, batch, 3), dt)
    return xs.reshape(x.shape)


def mix(rotor_speed: np.ndarray, vehicle: Vehicle | np.ndarray) -> np.ndarray:
    """Rotor speeds ``(..., 4)`` [rad/s] -> inputs ``(..., 4)`` ``[u1 N, u2, u3, u4 N m]``."""
    w = np.asarray(rotor_speed, dtype=np.float64)
    batch = w.shape[:-1]
    out = np.empty((int(np.prod(batch)), 4))
    _mix_batch(_rows(w, batch, 4), _params(vehicle, batch), out)
    return out.reshape(w.shape)


def allocate(u: np.ndarray, vehicle: Vehicle | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inputs ``(..., 4)`` -> rotor speeds ``(..., 4)`` within limits, and the
    saturation bit mask ``(...,)`` of :func:`allocate_kernel`."""
    u = np.asarray(u, dtype=np.float64)
    batch = u.shape[:-1]
    w = np.empty((int(np.prod(batch)), 4))
    flags = np.empty(int(np.prod(batch)), dtype=np.int64)
    _allocate_batch(_rows(u, batch, 4), _params(vehicle, batch), w, flags)
    return w.reshape(u.shape), flags.reshape(batch)
