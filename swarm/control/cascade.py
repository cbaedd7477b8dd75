"""The flight controller: outer PD position loop -> tilt inversion -> inner loops.

Outer loop (both controllers): PD on position gives a desired acceleration
``a = kp (r - p) + kd (r' - v) + r''``; its horizontal part is limited to
``g tan(tilt_max)`` (keeping its direction). The desired pitch and roll invert the
model's horizontal equations at the current yaw ``psi`` for a thrust that holds
altitude (``T cos(theta) cos(phi) = g``)::

    a_f = cos(psi) a_x + sin(psi) a_y = T sin(theta) cos(phi)
    a_l = sin(psi) a_x - cos(psi) a_y = T sin(phi)
    theta_d = atan(a_f / g),   phi_d = atan(a_l cos(theta_d) / g)

which is exact for level flight and reduces to the small-angle ``theta_d = a_f / g``,
``phi_d = a_l / g``; both angles are then clamped to ``tilt_max``.

Inner loops, per drone, one of:

- **LADRC** (:mod:`swarm.control.ladrc`) on altitude, pitch, roll, yaw. Attitude:
  ``b0 = 1/I`` and the torque is the channel's input. Altitude: ``z'' = f - g + b0 u1``
  with ``b0 = cos(theta) cos(phi) / m`` (tilt compensation) and gravity fed forward as a
  known term, so the observer's ``z3`` holds only what the model does not know. Both
  choices can be turned off in the scenario (then ``b0 = 1/m`` and gravity is part of
  the total disturbance).
- **Compensated PD** (:mod:`swarm.control.pd`): ``u = I (kp e + kd e' - known terms)``
  for the angles and ``u1 = m (kp e + kd e' + g + K6 z'/m) / (cos(theta) cos(phi))``.

Then attitude-first allocation to rotor speeds (:func:`swarm.model.dynamics.allocate_kernel`).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from swarm.control.adaptive import (
    adaptive_inner,
    adaptive_update,
)
from swarm.control.backstepping import (
    backstepping_inner,
)
from swarm.control.kinds import (
    K_ADAPTIVE,
    K_BACKSTEPPING,
    K_LADRC,
    K_MPC,
    K_PD,
    K_PYTHON,
    K_SCHEDULED,
    K_SMC,
    python_applied,
    python_outer,
    python_step,
)
from swarm.control.ladrc import (
    correct_kernel,
    law_kernel,
    predict_kernel,
)
from swarm.control.layout import (
    CMD_ATTITUDE,
    CMD_ROTORS,
    G_B0_PHI,
    G_B0_PSI,
    G_B0_THETA,
    G_B0_Z,
    G_CH,
    G_COMMAND,
    G_GFF,
    G_KIND,
    G_PD_ERR,
    G_PD_KD,
    G_PD_KP,
    G_POS_KD,
    G_POS_KP,
    G_POS_OBS,
    G_SLOT,
    G_TILT,
    G_TILTCOMP,
    G_WC_Z,
    R_AX,
    R_AY,
    R_AZ,
    R_VX,
    R_VY,
    R_VZ,
    R_X,
    R_Y,
    R_YAW,
    R_Z,
    S_ACC,
    S_CMD,
    S_POS_OBS,
    S_PREV_ERR,
    S_WSUM,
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
    X_VX,
    X_VY,
    X_VZ,
    X_X,
    X_Y,
    X_Z,
)
from swarm.control.mpc import G_MPC_EVERY, S_MPC_ACC, S_MPC_WAIT
from swarm.control.scheduled import (
    scheduled_inner,
    scheduled_update,
)
from swarm.control.smc import smc_inner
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
    P_WMAX,
    allocate_kernel,
    mix_kernel,
)


@numba.njit(cache=True, error_model="numpy")
def _pd_rate(c: np.ndarray, ch: int, e: float, rate_meas: float, rd: float,
             kd: float, on_error: bool, dt: float) -> float:
    """The PD derivative term for channel ``ch``; keeps the error for the next sample."""
    prev = c[S_PREV_ERR + ch]
    c[S_PREV_ERR + ch] = e
    if on_error:
        return 0.0 if math.isnan(prev) else kd * (e - prev) / dt
    return kd * (rd - rate_meas)


@numba.njit(cache=True, error_model="numpy")
def _ladrc_channel(c: np.ndarray, g: np.ndarray, ch: int, y: float, r: float, rd: float,
                   rdd: float, a_known: float, b0: float, d_out: np.ndarray) -> float:
    """Observer correction and control law of LADRC channel ``ch``; returns its input."""
    o = G_CH + 5 * ch
    correct_kernel(c, 3 * ch, y, g[o + 2], g[o + 3], g[o + 4])
    d_out[ch] = c[3 * ch + 2]
    return law_kernel(c, 3 * ch, r, rd, rdd, a_known, b0, g[o])


@numba.njit(cache=True, error_model="numpy")
def cascade_kernel(x: np.ndarray, ref: np.ndarray, c: np.ndarray, g: np.ndarray,
                   p: np.ndarray, dt: float, w_out: np.ndarray, u_out: np.ndarray,
                   d_out: np.ndarray, tgt: np.ndarray) -> int:
    """One control sample for one drone.

    Args:
        x: measured state ``(12,)``.
        ref: reference ``(N_REF,)`` ``[p (3), v (3), a (3), psi]``.
        c: controller state ``(N_CSTATE,)``, updated in place.
        g: packed gains ``(N_GAINS,)``; p: packed vehicle ``(N_PARAMS,)``.
        dt: sample time [s].
        w_out: rotor speeds to apply ``(4,)`` [rad/s] (written).
        u_out: inputs actually applied ``(4,)`` ``[u1, u2, u3, u4]`` (written).
        d_out: LESO total-disturbance estimates ``(4,)``, NaN without a LESO (written).
        tgt: scratch ``(TARGET,)``: the inner loops' target (written).

    Returns:
        The allocation's saturation bit mask.
    """
    grav = p[P_G]
    kind = int(g[G_KIND])
    command = int(g[G_COMMAND])
    if command == CMD_ROTORS:  # a policy's rotor speeds, within the rotors' limits
        return _rotors_commanded(c, p, w_out, u_out, d_out)
    # Outer PD position loop -> desired acceleration, horizontal part limited.
    kp, kd, tilt = g[G_POS_KP], g[G_POS_KD], g[G_TILT]
    if kind == K_MPC:  # the QP's command, solved every G_MPC_EVERY samples and held
        if c[S_MPC_WAIT] <= 0.0:
            _python_outer(int(g[G_SLOT]), x, ref, c[S_MPC_ACC:S_MPC_ACC + 2])
            c[S_MPC_WAIT] = g[G_MPC_EVERY]
        c[S_MPC_WAIT] -= 1.0
        ax, ay = c[S_MPC_ACC], c[S_MPC_ACC + 1]
    else:
        ax = kp * (ref[R_X] - x[X_X]) + kd * (ref[R_VX] - x[X_VX]) + ref[R_AX]
        ay = kp * (ref[R_Y] - x[X_Y]) + kd * (ref[R_VY] - x[X_VY]) + ref[R_AY]
    pos_obs = g[G_POS_OBS] != 0.0
    dx = dy = 0.0
    if pos_obs:  # cancel the estimated horizontal total disturbance
        o = G_POS_OBS
        correct_kernel(c, S_POS_OBS, x[X_X], g[o + 1], g[o + 2], g[o + 3])
        correct_kernel(c, S_POS_OBS + 3, x[X_Y], g[o + 1], g[o + 2], g[o + 3])
        dx, dy = c[S_POS_OBS + 2], c[S_POS_OBS + 5]
        ax -= dx
        ay -= dy
    a_lim = grav * math.tan(tilt)
    ah = math.sqrt(ax * ax + ay * ay)
    if ah > a_lim:
        ax *= a_lim / ah
        ay *= a_lim / ah
    # The net acceleration commanded: what the tilt asks for, plus the disturbance it
    # expects to cancel (a neighbour's feed-forward; the vertical part is set below).
    c[S_ACC], c[S_ACC + 1] = ax + dx, ay + dy
    sps, cps = math.sin(x[X_PSI]), math.cos(x[X_PSI])
    af = cps * ax + sps * ay
    al = sps * ax - cps * ay
    th_d = min(max(math.atan(af / grav), -tilt), tilt)
    ph_d = min(max(math.atan(al * math.cos(th_d) / grav), -tilt), tilt)
    ps_d = ref[R_YAW]
    if command == CMD_ATTITUDE:  # a policy's attitude targets, within the tilt limit
        th_d = min(max(c[S_CMD + 1], -tilt), tilt)
        ph_d = min(max(c[S_CMD + 2], -tilt), tilt)
        ps_d = c[S_CMD + 3]
    tgt[T_Z], tgt[T_DZ], tgt[T_DDZ] = ref[R_Z], ref[R_VZ], ref[R_AZ]
    tgt[T_THETA], tgt[T_PHI], tgt[T_PSI] = th_d, ph_d, ps_d

    m = p[P_MASS]
    cc = math.cos(x[X_THETA]) * math.cos(x[X_PHI])
    ladrc = kind == K_LADRC or kind == K_MPC
    b0z = g[G_B0_Z] * (cc if g[G_TILTCOMP] != 0.0 else 1.0)
    a_known_z = -grav if g[G_GFF] != 0.0 else 0.0
    if ladrc:
        u1 = _ladrc_channel(c, g, 0, x[X_Z], tgt[T_Z], ref[R_VZ], ref[R_AZ], a_known_z, b0z, d_out)
        wz = g[G_WC_Z]  # the law's own closed loop: the vertical acceleration it commands
        c[S_ACC + 2] = wz * wz * (tgt[T_Z] - c[0]) + 2.0 * wz * (ref[R_VZ] - c[1]) + ref[R_AZ]
        u2 = _ladrc_channel(c, g, 1, x[X_THETA], th_d, 0.0, 0.0, 0.0, g[G_B0_THETA], d_out)
        u3 = _ladrc_channel(c, g, 2, x[X_PHI], ph_d, 0.0, 0.0, 0.0, g[G_B0_PHI], d_out)
        u4 = _ladrc_channel(c, g, 3, x[X_PSI], ps_d, 0.0, 0.0, 0.0, g[G_B0_PSI], d_out)
    elif kind == K_PD:
        u1, u2, u3, u4 = _pd_inner(x, ref, tgt, c, g, p, dt, d_out)
    elif kind == K_ADAPTIVE:
        u1, u2, u3, u4 = adaptive_inner(x, ref, tgt, c, g, p, dt, d_out)
    elif kind == K_SCHEDULED:
        u1, u2, u3, u4 = scheduled_inner(x, ref, tgt, c, g, p, dt, d_out)
    elif kind == K_SMC:
        u1, u2, u3, u4 = smc_inner(x, ref, tgt, c, g, p, dt, d_out)
    elif kind == K_BACKSTEPPING:
        u1, u2, u3, u4 = backstepping_inner(x, ref, tgt, c, g, p, dt, d_out)
    else:  # a registered controller, in plain Python
        for ch in range(4):
            d_out[ch] = math.nan
        _python_step(int(g[G_SLOT]), x, tgt, u_out)
        u1, u2, u3, u4 = u_out[0], u_out[1], u_out[2], u_out[3]
        c[S_ACC + 2] = ref[R_AZ]

    if command == CMD_ATTITUDE:  # the policy's thrust (the altitude loop's is unused)
        u1 = c[S_CMD]
    flags = allocate_kernel(u1, u2, u3, u4, p, w_out)
    ua1, ua2, ua3, ua4, wsum = mix_kernel(w_out, p)
    u_out[0], u_out[1], u_out[2], u_out[3] = ua1, ua2, ua3, ua4
    c[S_WSUM] = wsum
    if pos_obs:  # the horizontal acceleration the applied thrust gives at this attitude
        sth, sph, cph = math.sin(x[X_THETA]), math.sin(x[X_PHI]), math.cos(x[X_PHI])
        predict_kernel(c, S_POS_OBS, ua1 / m * (sth * cph * cps + sph * sps), 1.0, 0.0, dt)
        predict_kernel(c, S_POS_OBS + 3, ua1 / m * (sth * cph * sps - sph * cps), 1.0, 0.0, dt)
    if ladrc:
        predict_kernel(c, 0, ua1, b0z, a_known_z, dt)
        predict_kernel(c, 3, ua2, g[G_B0_THETA], 0.0, dt)
        predict_kernel(c, 6, ua3, g[G_B0_PHI], 0.0, dt)
        predict_kernel(c, 9, ua4, g[G_B0_PSI], 0.0, dt)
    elif kind == K_ADAPTIVE:
        adaptive_update(x, c, g, p, u_out, dt)
    elif kind == K_SCHEDULED:
        scheduled_update(x, c, g, p, u_out, dt)
    elif kind == K_PYTHON:
        _python_applied(int(g[G_SLOT]), u_out)
    return flags


@numba.njit(cache=True, error_model="numpy")
def _rotors_commanded(c: np.ndarray, p: np.ndarray, w_out: np.ndarray, u_out: np.ndarray,
                      d_out: np.ndarray) -> int:
    """Rotor speeds from ``c[S_CMD:S_CMD + 4]``, clipped to ``[0, w_max]``; the inputs
    they give. Returns the saturation bit 1 if any speed was clipped."""
    clipped = 0
    for i in range(4):
        w = c[S_CMD + i]
        w_out[i] = min(max(w, 0.0), p[P_WMAX])
        if w_out[i] != w:
            clipped = 1
        d_out[i] = math.nan
    ua1, ua2, ua3, ua4, wsum = mix_kernel(w_out, p)
    u_out[0], u_out[1], u_out[2], u_out[3] = ua1, ua2, ua3, ua4
    c[S_WSUM] = wsum
    c[S_ACC] = c[S_ACC + 1] = c[S_ACC + 2] = 0.0  # (no controller: nothing commanded)
    return clipped


# A registered controller is Python: the kernel calls it through objmode (in functions
# of their own: inlined in the kernel's branches, objmode trips numba's code generation).
@numba.njit(cache=True)
def _python_step(slot: int, x: np.ndarray, tgt: np.ndarray, u: np.ndarray) -> None:
    with numba.objmode():
        python_step(slot, x, tgt, u)


@numba.njit(cache=True)
def _python_outer(slot: int, x: np.ndarray, ref: np.ndarray, out: np.ndarray) -> None:
    with numba.objmode():
        python_outer(slot, x, ref, out)


@numba.njit(cache=True)
def _python_applied(slot: int, u: np.ndarray) -> None:
    with numba.objmode():
        python_applied(slot, u)


@numba.njit(cache=True, error_model="numpy")
def _pd_inner(x: np.ndarray, ref: np.ndarray, tgt: np.ndarray, c: np.ndarray, g: np.ndarray,
              p: np.ndarray, dt: float, d_out: np.ndarray) -> tuple[float, float, float, float]:
    """The compensated PD inner loops (:mod:`swarm.control.pd`): ``u1 .. u4``."""
    grav, m = p[P_G], p[P_MASS]
    ix, iy, iz, ir, l_arm = p[P_IX], p[P_IY], p[P_IZ], p[P_IR], p[P_ARM]
    cc = math.cos(x[X_THETA]) * math.cos(x[X_PHI])
    pkp, pkd, on_err = g[G_PD_KP], g[G_PD_KD], g[G_PD_ERR] != 0.0
    dth, dph, dps, ws = x[X_DTHETA], x[X_DPHI], x[X_DPSI], c[S_WSUM]
    e0, e1, e2, e3 = (tgt[T_Z] - x[X_Z], tgt[T_THETA] - x[X_THETA], tgt[T_PHI] - x[X_PHI],
                      tgt[T_PSI] - x[X_PSI])
    a0 = pkp * e0 + _pd_rate(c, 0, e0, x[X_VZ], ref[R_VZ], pkd, on_err, dt) + ref[R_AZ]
    c[S_ACC + 2] = a0
    a1 = pkp * e1 + _pd_rate(c, 1, e1, dth, 0.0, pkd, on_err, dt)
    a2 = pkp * e2 + _pd_rate(c, 2, e2, dph, 0.0, pkd, on_err, dt)
    a3 = pkp * e3 + _pd_rate(c, 3, e3, dps, 0.0, pkd, on_err, dt)
    for ch in range(4):
        d_out[ch] = math.nan
    # Cancel the known model terms (gravity, drag, coupling, gyroscopic).
    u1 = m * (a0 + grav + p[P_K6] / m * x[X_VZ]) / max(cc, 0.1)
    u2 = ix * (a1 - ((iy - iz) / ix * dph * dps + ir / ix * dph * ws
                     - l_arm * p[P_K1] / ix * dth))
    u3 = iy * (a2 - ((iz - ix) / iy * dth * dps - ir / iy * dth * ws
                     - l_arm * p[P_K2] / iy * dph))
    u4 = iz * (a3 - ((ix - iy) / iz * dph * dth - l_arm * p[P_K3] / iz * dps))
    return u1, u2, u3, u4
