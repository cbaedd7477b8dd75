"""Gain-scheduled LADRC: ``omega_c`` and ``omega_o`` by flight mode.

The paper "implements a gain-scheduling version where omega_o and omega_c adapt based on
flight mode (e.g., hover vs. agile maneuvering)" and gives neither the modes nor the
values. This module is one reading of it.

**Modes.** Three, chosen by the reference speed ``|v_r| = |ref[3:6]|`` [m/s] with
thresholds ``v_cruise < v_agile`` and a hysteresis ``h`` (a mode is entered when
``|v_r|`` crosses its threshold, left when ``|v_r| + h`` falls below it)::

    hover   |v_r| <  v_cruise
    cruise  v_cruise <= |v_r| < v_agile
    agile   |v_r| >= v_agile

The reference speed is what the kernel has; a mission's mode signal (take-off,
inspection, race) could replace it: the blend below does not care where the mode
comes from, only the mode slot ``c[S_MODE]`` would be written by it instead.

**Scales.** Per mode, a factor on each channel group's ``omega_c`` and ``omega_o``
(groups: altitude; pitch and roll; yaw) times the ``[controller.ladrc]`` bandwidths.
Scales, not absolute values, so the scheduled controller is tuned where LADRC is, and
all ones is LADRC.

**Bumpless switching.** The effective scales ``sigma`` follow the mode's ``sigma_m``
through a first-order blend of time constant ``tau``, discretised exactly (a step
response sampled at ``dt``), snapped onto ``sigma_m`` when within ``1e-12``::

    sigma+ = sigma + (1 - exp(-dt / tau)) (sigma_m - sigma)
    wc = sigma_c wc_nom,   wo = sigma_o wo_nom
    (l1, l2, l3) = observer_gains(wo, dt)          (every sample, in the kernel)

The observer's state is never touched, only the gains it corrects with, and the law
``u = (wc^2 (r - z1) + 2 wc (r' - z2) + r'' - z3 - a) / b0`` is continuous in ``wc``:
so ``z`` and ``u`` stay continuous, and the change of ``u`` a switch adds is spread
over ``tau``. ``tau = 0`` switches at once (the bump that the blend removes). While
``sigma_o = 1`` exactly the packed gains are used (bit for bit LADRC's).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from swarm.control.ladrc import correct_kernel, law_kernel, predict_kernel
from swarm.control.layout import (
    G_B0_PHI,
    G_B0_PSI,
    G_B0_THETA,
    G_B0_Z,
    G_CH,
    G_GFF,
    G_TILTCOMP,
    G_X,
    R_VX,
    R_VY,
    R_VZ,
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

MODES = ("hover", "cruise", "agile")
M_HOVER, M_CRUISE, M_AGILE = range(len(MODES))
GROUPS = (0, 1, 1, 2)  # each channel's (z, theta, phi, psi) group: altitude, tilt, yaw
N_GROUPS = 3

# This kind's gains, g[G_X:G_X + 26].
H_CRUISE, H_AGILE, H_HYST = G_X, G_X + 1, G_X + 2  # speed thresholds, hysteresis [m/s]
H_BLEND = G_X + 3  # the blend's step 1 - exp(-dt / tau) [-]
H_WC = G_X + 4  # omega_c scales (9) at H_WC + 3 mode + group
H_WO = H_WC + 3 * N_GROUPS  # omega_o scales (9) at H_WO + 3 mode + group
H_WO_NOM = H_WO + 3 * N_GROUPS  # per channel (4): the nominal omega_o [rad/s]
H_END = H_WO_NOM + 4

# This kind's state, c[S_X:S_X + 9].
S_SC = S_X  # per channel (4): the blended omega_c scale [-]
S_SO = S_X + 4  # per channel (4): the blended omega_o scale [-]
S_MODE = S_X + 8  # the mode (M_*), as a float
S_END = S_X + 9

SNAP = 1e-12  # the blend lands on the mode's scale within this (relative)


def _scales(doc: str, default: tuple[float, float, float]) -> tuple[float, float, float]:
    return spec(default, lo=0.1, hi=10.0, unit="", doc=doc + " (altitude, pitch and roll, "
                "yaw), times [controller.ladrc]'s")


@dataclass(frozen=True)
class ScheduleGains:
    """The ``[controller.scheduled_ladrc]`` table: the modes' bandwidth scales.

    The defaults keep the paper's bandwidths (its hover tuning) in hover and raise every
    channel by 1.2 in cruise and 1.5 in agile flight, where a fast reference needs the
    attitude to follow the outer loop's tilt with less lag; the observer is scaled with
    the controller, so ``wo / wc`` stays the paper's 3. A reading, not a tuning to a
    figure: agile's pitch and roll ``wo = 135 rad/s`` is still ``0.135 / dt`` at 1 kHz.
    """

    cruise_speed_mps: float = spec(0.5, lo=0.0, hi=100.0, unit="m/s",  # [m/s]
                                   doc="reference speed from which cruise is flown")
    agile_speed_mps: float = spec(3.0, lo=0.0, hi=100.0, unit="m/s",  # [m/s]
                                  doc="reference speed from which agile is flown")
    hysteresis_mps: float = spec(0.1, lo=0.0, hi=10.0, unit="m/s",  # [m/s]
                                 doc="a mode is left this far below its threshold")
    # 1 s: three times the slowest loop's time constant (altitude, 1 / 2.99 rad/s), so a
    # 20 % bandwidth step changes no input much faster than smooth flight does (the test
    # checks 2.5x); modes change over seconds, and the hysteresis keeps them from chattering.
    blend_time_s: float = spec(1.0, lo=0.0, hi=10.0, unit="s",  # [s]
                               doc="time constant of the bandwidths' move to a new "
                                   "mode's (0: switch at once)")
    hover_omega_c_scale: tuple[float, float, float] = _scales(  # [-]
        "hover omega_c scales", (1.0, 1.0, 1.0))
    hover_omega_o_scale: tuple[float, float, float] = _scales(  # [-]
        "hover omega_o scales", (1.0, 1.0, 1.0))
    cruise_omega_c_scale: tuple[float, float, float] = _scales(  # [-]
        "cruise omega_c scales", (1.2, 1.2, 1.2))
    cruise_omega_o_scale: tuple[float, float, float] = _scales(  # [-]
        "cruise omega_o scales", (1.2, 1.2, 1.2))
    agile_omega_c_scale: tuple[float, float, float] = _scales(  # [-]
        "agile omega_c scales", (1.5, 1.5, 1.5))
    agile_omega_o_scale: tuple[float, float, float] = _scales(  # [-]
        "agile omega_o scales", (1.5, 1.5, 1.5))

    def __post_init__(self) -> None:
        for name in ("hover_omega_c_scale", "hover_omega_o_scale", "cruise_omega_c_scale",
                     "cruise_omega_o_scale", "agile_omega_c_scale", "agile_omega_o_scale"):
            if len(getattr(self, name)) != N_GROUPS:
                raise ValueError(f"{name}: expected {N_GROUPS} numbers (altitude, pitch and "
                                 f"roll, yaw), got {len(getattr(self, name))}")
        check_ranges(self)
        if not self.agile_speed_mps > self.cruise_speed_mps:
            raise ValueError(f"agile_speed_mps: must be > cruise_speed_mps "
                             f"{self.cruise_speed_mps:g}, got {self.agile_speed_mps:g}")
        if self.cruise_speed_mps > 0 and not self.hysteresis_mps < self.cruise_speed_mps:
            raise ValueError(f"hysteresis_mps: must be < cruise_speed_mps "
                             f"{self.cruise_speed_mps:g} (else hover is never re-entered), "
                             f"got {self.hysteresis_mps:g}")

    def omega_c_scales(self) -> tuple[tuple[float, float, float], ...]:
        """The ``omega_c`` scales by mode (:data:`MODES`), then group."""
        return (self.hover_omega_c_scale, self.cruise_omega_c_scale, self.agile_omega_c_scale)

    def omega_o_scales(self) -> tuple[tuple[float, float, float], ...]:
        """The ``omega_o`` scales by mode (:data:`MODES`), then group."""
        return (self.hover_omega_o_scale, self.cruise_omega_o_scale, self.agile_omega_o_scale)


def pack_scheduled(gains: ScheduleGains, vehicle: Vehicle, dt: float, g: np.ndarray) -> None:
    """Write this kind's slots ``g[..., G_X:H_END]`` of packed gains ``g (..., N_GAINS)``
    for sample time ``dt`` [s]. ``g`` must already hold the LADRC channels
    (``ControllerConfig.packed``): the nominal ``omega_o`` is read back from ``l1 = 1 -
    exp(-3 wo dt)`` (``vehicle`` is not needed)."""
    g[..., H_CRUISE], g[..., H_AGILE] = gains.cruise_speed_mps, gains.agile_speed_mps
    g[..., H_HYST] = gains.hysteresis_mps
    tau = gains.blend_time_s
    g[..., H_BLEND] = 1.0 if tau == 0 else -math.expm1(-dt / tau)
    g[..., H_WC : H_WC + 9] = np.ravel(gains.omega_c_scales())
    g[..., H_WO : H_WO + 9] = np.ravel(gains.omega_o_scales())
    for ch in range(4):
        g[..., H_WO_NOM + ch] = -np.log1p(-g[..., G_CH + 5 * ch + 2]) / (3.0 * dt)


def init_scheduled(x0: np.ndarray, g: np.ndarray, c: np.ndarray) -> None:
    """This kind's state in ``c (..., N_CSTATE)``: in hover, at hover's scales from
    ``g (..., N_GAINS)`` (``x0 (..., 12)`` is not needed)."""
    for ch in range(4):
        c[..., S_SC + ch] = g[..., H_WC + 3 * M_HOVER + GROUPS[ch]]
        c[..., S_SO + ch] = g[..., H_WO + 3 * M_HOVER + GROUPS[ch]]
    c[..., S_MODE] = M_HOVER


@numba.njit(cache=True, error_model="numpy")
def observer_gains_kernel(omega_o: float, dt: float) -> tuple[float, float, float]:
    """:func:`swarm.control.ladrc.observer_gains` in the kernel: ``(l1, l2, l3)``."""
    beta = math.exp(-omega_o * dt)
    ob = 1.0 - beta
    return 1.0 - beta * beta * beta, 1.5 / dt * ob * ob * (1.0 + beta), ob * ob * ob / (dt * dt)


@numba.njit(cache=True, error_model="numpy")
def _raw_mode(speed: float, g: np.ndarray) -> int:
    return (1 if speed >= g[H_CRUISE] else 0) + (1 if speed >= g[H_AGILE] else 0)


@numba.njit(cache=True, error_model="numpy")
def mode_kernel(ref: np.ndarray, c: np.ndarray, g: np.ndarray) -> int:
    """The mode for reference ``ref (N_REF,)`` from the last one in ``c``, with the
    hysteresis; written to ``c[S_MODE]``."""
    speed = math.sqrt(ref[R_VX] * ref[R_VX] + ref[R_VY] * ref[R_VY] + ref[R_VZ] * ref[R_VZ])
    mode = int(c[S_MODE])
    up, down = _raw_mode(speed, g), _raw_mode(speed + g[H_HYST], g)
    if up > mode:
        mode = up
    elif down < mode:
        mode = down
    c[S_MODE] = mode
    return mode


@numba.njit(cache=True, error_model="numpy")
def _blend(c: np.ndarray, i: int, target: float, a: float) -> float:
    s = c[i] + a * (target - c[i])
    if abs(target - s) <= SNAP * abs(target):
        s = target
    c[i] = s
    return s


@numba.njit(cache=True, error_model="numpy")
def _channel(c: np.ndarray, g: np.ndarray, ch: int, mode: int, dt: float, y: float,
             r: float, rd: float, rdd: float, a_known: float, b0: float,
             d_out: np.ndarray) -> tuple[float, float]:
    """Blend, correct, law of channel ``ch``; returns ``(u, wc)``."""
    o, grp, a = G_CH + 5 * ch, GROUPS[ch], g[H_BLEND]
    sc = _blend(c, S_SC + ch, g[H_WC + 3 * mode + grp], a)
    so = _blend(c, S_SO + ch, g[H_WO + 3 * mode + grp], a)
    if so == 1.0:
        l1, l2, l3 = g[o + 2], g[o + 3], g[o + 4]
    else:
        l1, l2, l3 = observer_gains_kernel(so * g[H_WO_NOM + ch], dt)
    correct_kernel(c, 3 * ch, y, l1, l2, l3)
    d_out[ch] = c[3 * ch + 2]
    wc = sc * g[o]
    return law_kernel(c, 3 * ch, r, rd, rdd, a_known, b0, wc), wc


@numba.njit(cache=True, error_model="numpy")
def _altitude_terms(x: np.ndarray, g: np.ndarray, p: np.ndarray) -> tuple[float, float]:
    """``(b0 of u1, a_known)`` of the altitude channel, as the cascade's LADRC branch."""
    tilt = math.cos(x[X_THETA]) * math.cos(x[X_PHI]) if g[G_TILTCOMP] != 0.0 else 1.0
    return g[G_B0_Z] * tilt, (-p[P_G] if g[G_GFF] != 0.0 else 0.0)


@numba.njit(cache=True, error_model="numpy")
def scheduled_inner(x: np.ndarray, ref: np.ndarray, tgt: np.ndarray, c: np.ndarray,
                    g: np.ndarray, p: np.ndarray, dt: float,
                    d_out: np.ndarray) -> tuple[float, float, float, float]:
    """The mode, the blended bandwidths, and the four channels' corrections and laws.

    Args: as :func:`swarm.control.cascade.cascade_kernel`'s (``tgt (TARGET,)`` already
    written by the outer loop). Writes ``d_out (4,)`` (the ``z3``'s), ``c[S_ACC + 2]``
    and this kind's state. Returns ``(u1 [N], u2, u3, u4 [N m])``.
    """
    mode = mode_kernel(ref, c, g)
    b0z, a_known_z = _altitude_terms(x, g, p)
    u1, wz = _channel(c, g, 0, mode, dt, x[X_Z], tgt[T_Z], tgt[T_DZ], tgt[T_DDZ], a_known_z,
                      b0z, d_out)
    c[S_ACC + 2] = wz * wz * (tgt[T_Z] - c[0]) + 2.0 * wz * (tgt[T_DZ] - c[1]) + tgt[T_DDZ]
    u2, _ = _channel(c, g, 1, mode, dt, x[X_THETA], tgt[T_THETA], 0.0, 0.0, 0.0, g[G_B0_THETA],
                     d_out)
    u3, _ = _channel(c, g, 2, mode, dt, x[X_PHI], tgt[T_PHI], 0.0, 0.0, 0.0, g[G_B0_PHI],
                     d_out)
    u4, _ = _channel(c, g, 3, mode, dt, x[X_PSI], tgt[T_PSI], 0.0, 0.0, 0.0, g[G_B0_PSI],
                     d_out)
    return u1, u2, u3, u4


@numba.njit(cache=True, error_model="numpy")
def scheduled_update(x: np.ndarray, c: np.ndarray, g: np.ndarray, p: np.ndarray,
                     u_applied: np.ndarray, dt: float) -> None:
    """After allocation: the observers' predictions with the applied ``u_applied (4,)``
    (the prediction does not depend on the bandwidths)."""
    b0z, a_known_z = _altitude_terms(x, g, p)
    predict_kernel(c, 0, u_applied[0], b0z, a_known_z, dt)
    for ch in range(1, 4):
        predict_kernel(c, 3 * ch, u_applied[ch], g[G_CH + 5 * ch + 1], 0.0, dt)
