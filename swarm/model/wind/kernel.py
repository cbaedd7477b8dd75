"""The JIT kernel: the one implementation of the field, and the packed layout it reads.

:func:`wind_kernel` sums, at one point ``(t, x, y, z)``, the three sources of the field
(see :mod:`swarm.model.wind`) from three packed arrays built by
:class:`swarm.model.wind.field.WindField`:

* the mean wind with shear (:mod:`swarm.model.wind.shear`), from ``params``;
* the turbulence's Fourier modes (:mod:`swarm.model.wind.modes`), advected with ``U_adv``::

      u_turb(p, t) = sum_j a_j e_c(j) cos(k_j . (p - U_adv t) + phi_j),  e_c(j): e1, e2 or e3

  summed per component in the wind frame, then rotated once with ``e1 = (e1x, e1y, 0)``,
  ``e2 = (-e1y, e1x, 0)``, ``e3 = z``;
* the 1-cosine gust fronts (:mod:`swarm.model.wind.gusts`), from ``gusts``.

The mode sum uses :func:`fast_cos` (branch-free arithmetic, 2.3e-16 absolute) rather than
libm's cos, so the compiler vectorises it.

Every jitted function of the field and the layout constants they read (which numba
freezes into the machine code) live in this one file, so the layout and its only reader
cannot drift apart. numba's ``cache=True`` checks a cached kernel only against its own
source file; :mod:`swarm` keys the cache folder by a hash of the whole package's source,
so a change here also renews the cached callers elsewhere (``swarm.engine.sim``).
"""

from __future__ import annotations

import math

import numba
import numpy as np

# ---------------------------------------------------------------------------------------
# Packed layout. All arrays float64, C-contiguous, read-only.
#
# params (N_PARAMS,):
P_E1X = 0  # mean-wind unit vector x = cos(direction)                    [-]
P_E1Y = 1  # mean-wind unit vector y = sin(direction)                    [-]
P_SPEED = 2  # u_ref, mean wind speed at ref_height_m                    [m/s]
P_SHEAR = 3  # profile code: SHEAR_NONE, SHEAR_POWER or SHEAR_LOG        [-]
P_H_REF = 4  # reference height h_ref                                    [m]
P_ALPHA = 5  # power-law exponent alpha                                  [-]
P_Z0 = 6  # log-profile roughness length z0                              [m]
P_H_MIN = 7  # altitude clamp of the active profile                      [m]
P_INV_LOG_REF = 8  # 1 / ln(h_ref / z0)                                  [-]
P_ADV_X = 9  # turbulence advection velocity x                           [m/s]
P_ADV_Y = 10  # turbulence advection velocity y                          [m/s]
P_LAYOUT = 11  # PACK_LAYOUT_VERSION                                     [-]
N_PARAMS = 12
#
# modes (MODE_COLUMNS, 3 M), one column per mode (so each quantity is contiguous and the
# mode sum vectorises), columns [0, M) the u modes, [M, 2 M) v, [2 M, 3 M) w; 0 columns
# when turbulence is off or sigma is zero:
M_KX, M_KY, M_KZ = 0, 1, 2  # inertial wavevector k                      [rad/m]
M_PHASE = 3  # phi_j                                                      [rad]
M_AMPLITUDE = 4  # a = sqrt(2 sigma_c^2 / M)                              [m/s]
MODE_COLUMNS = 5
#
# gusts (G, GUST_COLUMNS), one row per gust:
G_T0 = 0  # start time t0                                                [s]
G_OX, G_OY, G_OZ = 1, 2, 3  # where the front is at t0, p0                [m]
G_NX, G_NY, G_NZ = 4, 5, 6  # unit travel direction n (nz = 0)           [-]
G_SPEED = 7  # front speed c                                             [m/s]
G_HX, G_HY, G_HZ = 8, 9, 10  # (V_m / 2) times the unit gust direction    [m/s]
G_TWO_D = 11  # 2 d_m, the gust length                                   [m]
G_PI_OVER_D = 12  # pi / d_m                                             [rad/m]
G_FROM_ORIGIN = 13  # 1: no air upstream of p0 (the front starts there at t0)  [-]
GUST_COLUMNS = 14
# ---------------------------------------------------------------------------------------
PACK_LAYOUT_VERSION = 3

SHEAR_NONE = 0.0  # params[P_SHEAR] of the "none" profile
SHEAR_POWER = 1.0  # of the "power" profile
SHEAR_LOG = 2.0  # of the "log" profile

# Which sources velocity_batch sums (bit flags).
SOURCE_MEAN = 1
SOURCE_TURBULENCE = 2
SOURCE_GUSTS = 4
SOURCE_ALL = SOURCE_MEAN | SOURCE_TURBULENCE | SOURCE_GUSTS

# fast_cos: Cody-Waite reduction by pi/2 (a 33-bit head, so q * _PIO2_HI is exact for
# |q| < 2^20, i.e. |x| < 1.6e6 rad) and the fdlibm minimax polynomials for sin and cos
# on [-pi/4, pi/4]; the quadrant is picked with selects, not a data-dependent branch.
_INV_PIO2 = 6.36619772367581382433e-01  # 2 / pi
_PIO2_HI = 1.57079632673412561417e00  # first 33 bits of pi / 2
_PIO2_LO = 6.07710050650619224932e-11  # pi / 2 - _PIO2_HI
_C1 = 4.16666666666666019037e-02
_C2 = -1.38888888888741095749e-03
_C3 = 2.48015872894767294178e-05
_C4 = -2.75573143513906633035e-07
_C5 = 2.08757232129817482790e-09
_C6 = -1.13596475577881948265e-11
_S1 = -1.66666666666666324348e-01
_S2 = 8.33333333332248946124e-03
_S3 = -1.98412698298579493134e-04
_S4 = 2.75573137070700676789e-06
_S5 = -2.50507602534068634195e-08
_S6 = 1.58969099521155010221e-10


@numba.njit(cache=True, fastmath=False)
def fast_cos(x: float) -> float:
    """cos(x) within 2.3e-16 absolute for |x| < 1.6e6, about 2.5x faster than libm here.

    The turbulence sum is 3 M cosines of unrelated arguments, where libm's branches
    mispredict; this one is branch-free arithmetic (and independent of the libm build).
    """
    q = math.floor(x * _INV_PIO2 + 0.5)
    r = (x - q * _PIO2_HI) - q * _PIO2_LO
    z = r * r
    c = 1.0 - 0.5 * z + z * z * (_C1 + z * (_C2 + z * (_C3 + z * (_C4 + z * (_C5 + z * _C6)))))
    s = r + r * z * (_S1 + z * (_S2 + z * (_S3 + z * (_S4 + z * (_S5 + z * _S6)))))
    n = q - 4.0 * math.floor(q * 0.25)  # q mod 4, kept a float: the loop vectorises
    # cos(r + n pi / 2) = c, -s, -c, s
    v = s if (n == 1.0 or n == 3.0) else c
    return -v if (n == 1.0 or n == 2.0) else v


@numba.njit(cache=True, fastmath=False)
def mean_speed_kernel(pz: float, params: np.ndarray) -> float:
    """The mean wind's speed ``U(h)`` at altitude ``pz`` [m] (:mod:`swarm.model.wind.shear`
    states the profiles): the one formula, for the drones and for the advection."""
    speed = params[P_SPEED]
    shear = params[P_SHEAR]
    if shear == SHEAR_POWER:
        h = max(pz, params[P_H_MIN])
        speed = speed * (h / params[P_H_REF]) ** params[P_ALPHA]
    elif shear == SHEAR_LOG:
        h = max(pz, params[P_H_MIN])
        speed = speed * math.log(h / params[P_Z0]) * params[P_INV_LOG_REF]
    return speed


@numba.njit(cache=True, fastmath=False)
def _mean_kernel(pz: float, params: np.ndarray) -> tuple[float, float, float]:
    if params[P_SPEED] == 0.0:
        return 0.0, 0.0, 0.0
    speed = mean_speed_kernel(pz, params)
    return speed * params[P_E1X], speed * params[P_E1Y], 0.0


@numba.njit(cache=True, fastmath=False)
def _turbulence_kernel(
    t: float, px: float, py: float, pz: float, params: np.ndarray, modes: np.ndarray,
    terms: np.ndarray
) -> tuple[float, float, float]:
    n = modes.shape[1] // 3
    if n == 0:
        return 0.0, 0.0, 0.0
    xs = px - params[P_ADV_X] * t
    ys = py - params[P_ADV_Y] * t
    u = _mode_sum(xs, ys, pz, modes, 0, n, terms)  # along the wind
    v = _mode_sum(xs, ys, pz, modes, n, 2 * n, terms)  # across
    w = _mode_sum(xs, ys, pz, modes, 2 * n, 3 * n, terms)  # vertical
    e1x = params[P_E1X]
    e1y = params[P_E1Y]
    return e1x * u - e1y * v, e1y * u + e1x * v, w


@numba.njit(cache=True, fastmath=False)
def _mode_sum(xs: float, ys: float, zs: float, modes: np.ndarray, start: int, stop: int,
              terms: np.ndarray) -> float:
    # The terms first, then their sum in order: the first loop vectorises (an in-order
    # float sum cannot), 2x faster here with the same result to the bit.
    for j in range(start, stop):
        theta = (modes[M_KX, j] * xs + modes[M_KY, j] * ys + modes[M_KZ, j] * zs
                 + modes[M_PHASE, j])
        terms[j - start] = modes[M_AMPLITUDE, j] * fast_cos(theta)
    acc = 0.0
    for j in range(stop - start):
        acc += terms[j]
    return acc


@numba.njit(cache=True, fastmath=False)
def _gust_kernel(
    t: float, px: float, py: float, pz: float, gusts: np.ndarray
) -> tuple[float, float, float]:
    vx = 0.0
    vy = 0.0
    vz = 0.0
    for g in range(gusts.shape[0]):
        # s = c (t - t0) - n . (p - p0), the distance into the gust
        along = (
            gusts[g, G_NX] * (px - gusts[g, G_OX])
            + gusts[g, G_NY] * (py - gusts[g, G_OY])
            + gusts[g, G_NZ] * (pz - gusts[g, G_OZ])
        )
        s = gusts[g, G_SPEED] * (t - gusts[g, G_T0]) - along
        if gusts[g, G_FROM_ORIGIN] > 0.0 and along < 0.0:
            continue  # upstream of where the front starts: it never blew there
        if s >= 0.0 and s <= gusts[g, G_TWO_D]:
            shape = 1.0 - math.cos(s * gusts[g, G_PI_OVER_D])
            vx += gusts[g, G_HX] * shape
            vy += gusts[g, G_HY] * shape
            vz += gusts[g, G_HZ] * shape
    return vx, vy, vz


@numba.njit(cache=True, fastmath=False)
def wind_kernel(
    t: float,
    px: float,
    py: float,
    pz: float,
    params: np.ndarray,
    modes: np.ndarray,
    gusts: np.ndarray,
    terms: np.ndarray,
) -> tuple[float, float, float]:
    """Air velocity at one point: mean + turbulence + gusts. No allocation: ``terms`` is
    the caller's scratch of at least ``modes.shape[1] // 3`` floats.

    Args:
        t: Time [s].
        px: Position x [m].
        py: Position y [m].
        pz: Position z, the altitude [m].
        params: Packed parameters, shape (N_PARAMS,) (see the layout above).
        modes: Packed Fourier modes, shape (MODE_COLUMNS, 3 M).
        gusts: Packed gusts, shape (G, GUST_COLUMNS).

    Returns:
        (vx, vy, vz), the air velocity in the inertial frame [m/s].
    """
    mx, my, mz = _mean_kernel(pz, params)
    tx, ty, tz = _turbulence_kernel(t, px, py, pz, params, modes, terms)
    gx, gy, gz = _gust_kernel(t, px, py, pz, gusts)
    return mx + tx + gx, my + ty + gy, mz + tz + gz


@numba.njit(cache=True, fastmath=False)
def velocity_batch(
    t: float,
    positions: np.ndarray,
    params: np.ndarray,
    modes: np.ndarray,
    gusts: np.ndarray,
    which: int,
    out: np.ndarray,
) -> None:
    """Write into ``out`` (N, 3) the sources flagged in ``which`` at ``positions`` (N, 3).

    ``which == SOURCE_ALL`` is :func:`wind_kernel` itself, point by point [m/s].
    """
    terms = np.empty(modes.shape[1] // 3)
    for i in range(positions.shape[0]):
        px = positions[i, 0]
        py = positions[i, 1]
        pz = positions[i, 2]
        if which == SOURCE_ALL:
            vx, vy, vz = wind_kernel(t, px, py, pz, params, modes, gusts, terms)
        else:
            vx = 0.0
            vy = 0.0
            vz = 0.0
            if which & SOURCE_MEAN:
                ax, ay, az = _mean_kernel(pz, params)
                vx += ax
                vy += ay
                vz += az
            if which & SOURCE_TURBULENCE:
                ax, ay, az = _turbulence_kernel(t, px, py, pz, params, modes, terms)
                vx += ax
                vy += ay
                vz += az
            if which & SOURCE_GUSTS:
                ax, ay, az = _gust_kernel(t, px, py, pz, gusts)
                vx += ax
                vy += ay
                vz += az
        out[i, 0] = vx
        out[i, 1] = vy
        out[i, 2] = vz
