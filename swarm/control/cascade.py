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

Then attitude-first allocation to rotor speeds (:func:`swarm.dynamics.allocate_kernel`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numba
import numpy as np

from swarm.control import kinds
from swarm.control.adaptive import (
    AdaptiveGains,
    adaptive_inner,
    adaptive_update,
    init_adaptive,
    pack_adaptive,
)
from swarm.control.backstepping import (
    BacksteppingGains,
    backstepping_inner,
    init_backstepping,
    pack_backstepping,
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
    LadrcGains,
    correct_kernel,
    law_kernel,
    observer_gains,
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
    G_X,
    N_CSTATE,
    N_GAINS,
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
    X_VX,
    X_VY,
    X_VZ,
    X_X,
    X_Y,
    X_Z,
)
from swarm.control.mpc import MpcGains
from swarm.control.pd import PdGains
from swarm.control.scheduled import (
    ScheduleGains,
    init_scheduled,
    pack_scheduled,
    scheduled_inner,
    scheduled_update,
)
from swarm.control.smc import SmcGains, init_smc, pack_smc, smc_inner
from swarm.dynamics import (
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
    Vehicle,
    allocate_kernel,
    mix_kernel,
)
from swarm.ranges import check_ranges, spec

CONTROLLERS = kinds.BUILTIN  # the built-in kinds (a user's register too: kinds.names())
# the kinds with observers, which can use the position observer
LESO_KINDS = ("ladrc", "adaptive_ladrc", "scheduled_ladrc", "mpc")
# The mpc kind's own slots: samples between solves; its state: samples left until the
# next solve, and the command it holds (2) [m/s^2].
G_MPC_EVERY = G_X
S_MPC_WAIT, S_MPC_ACC = S_X, S_X + 1
OBSERVER_MIN_RAD_S = 0.01  # the slowest LESO bandwidth a scenario may set [rad/s]



@dataclass(frozen=True)
class PositionGains:
    """Outer PD position loop (the paper: kp = kd = 5 on x and y)."""

    kp: float = spec(5.0, lo=1e-3, hi=1e3, unit="1/s^2",  # [1/s^2]
                     doc="proportional gain on position")
    kd: float = spec(5.0, lo=1e-3, hi=1e3, unit="1/s",  # [1/s]
                     doc="derivative gain on position")
    tilt_max_deg: float = spec(30.0, lo=1.0, hi=89.0, unit="deg",  # [deg]
                               doc="limit on the commanded pitch and roll")
    # Not in the paper: a LESO on x and y that estimates the horizontal total disturbance
    # (wind, drag, d(t)) and cancels it in the outer loop; 0 = off (the paper's PD).
    # Used by the LADRC controller only (the PD baseline has no observer).
    observer_omega_o: float = spec(0.0, lo=0.0, hi=500.0, unit="rad/s",  # [rad/s]
                                   doc="bandwidth of a LESO on x and y that cancels the "
                                       "horizontal disturbance (not in the paper; 0: "
                                       "off; LADRC only)")

    def __post_init__(self) -> None:
        if not self.kp > 0:
            raise ValueError(f"kp: must be > 0, got {self.kp}")
        if not self.kd > 0:
            raise ValueError(f"kd: must be > 0, got {self.kd}")
        if not 0 < self.tilt_max_deg < 90:
            raise ValueError(f"tilt_max_deg: must be in (0, 90), got {self.tilt_max_deg}")
        if self.observer_omega_o < 0:
            raise ValueError(f"observer_omega_o: must be >= 0, got {self.observer_omega_o}")
        check_ranges(self)
        if 0 < self.observer_omega_o < OBSERVER_MIN_RAD_S:  # (slower is no observer at all)
            raise ValueError(f"observer_omega_o: {self.observer_omega_o:g} is neither 0 (off) "
                             f"nor in [{OBSERVER_MIN_RAD_S:g}, 500] rad/s")


@dataclass(frozen=True)
class LadrcSet:
    """LADRC gains per inner channel (the paper's values by default)."""

    z: LadrcGains = field(default_factory=lambda: LadrcGains(2.99, 10.0))
    theta: LadrcGains = field(default_factory=lambda: LadrcGains(30.0, 90.0))
    phi: LadrcGains = field(default_factory=lambda: LadrcGains(30.0, 90.0))
    psi: LadrcGains = field(default_factory=lambda: LadrcGains(15.0, 45.0))
    gravity_feedforward: bool = True  # -g as a known term (else the LESO estimates it)
    tilt_compensation: bool = True  # altitude b0 = cos(theta) cos(phi) / m (else 1/m)

    def channels(self) -> tuple[LadrcGains, LadrcGains, LadrcGains, LadrcGains]:
        """The four channels in input order (u1 altitude, u2 pitch, u3 roll, u4 yaw)."""
        return (self.z, self.theta, self.phi, self.psi)


@dataclass(frozen=True)
class ControllerConfig:
    """Everything one drone's flight controller needs."""

    kind: str = spec("ladrc", doc="the flight controller: one of "
                     f"{', '.join(kinds.BUILTIN)}, or a kind a user registered "
                     "(swarm.control.kinds.register; its table: [controller.<kind>])")
    position: PositionGains = field(default_factory=PositionGains)
    ladrc: LadrcSet = field(default_factory=LadrcSet)
    pd: PdGains = field(default_factory=PdGains)
    adaptive_ladrc: AdaptiveGains = field(default_factory=AdaptiveGains)  # + [controller.ladrc]
    scheduled_ladrc: ScheduleGains = field(default_factory=ScheduleGains)  # + [controller.ladrc]
    smc: SmcGains = field(default_factory=SmcGains)
    backstepping: BacksteppingGains = field(default_factory=BacksteppingGains)
    mpc: MpcGains = field(default_factory=MpcGains)  # + [controller.ladrc] inner loops
    # The [controller.<kind>] tables of registered kinds: (kind, its params) pairs.
    custom: tuple[tuple[str, Any], ...] = field(default=(), metadata={"tables": True})

    def __post_init__(self) -> None:
        kinds.code(self.kind)  # (a ValueError naming the kinds there are)

    @staticmethod
    def extra_tables() -> dict[str, type]:
        """The tables a scenario's [controller] may hold besides its fields: each
        registered kind's parameters."""
        return {k.name: k.params for k in kinds.registered().values() if k.params is not None}

    def params_of(self, kind: str) -> Any:
        """The parameters of registered ``kind``: its table, else its defaults (None if
        it has no parameters)."""
        for name, params in self.custom:
            if name == kind:
                return params
        cls = kinds.registered()[kind].params
        return None if cls is None else cls()

    def packed(self, vehicle: Vehicle, dt: float) -> np.ndarray:
        """Gains as the ``(N_GAINS,)`` vector the kernel reads, nominal ``b0`` resolved."""
        g = np.zeros(N_GAINS)
        g[G_KIND] = kinds.code(self.kind)
        g[G_POS_KP], g[G_POS_KD] = self.position.kp, self.position.kd
        g[G_TILT] = math.radians(self.position.tilt_max_deg)
        ix, iy, iz = vehicle.inertia_kg_m2
        nominal = (1.0 / vehicle.mass_kg, 1.0 / ix, 1.0 / iy, 1.0 / iz)
        for c, (ch, b0) in enumerate(zip(self.ladrc.channels(), nominal, strict=True)):
            g[G_CH + 5 * c : G_CH + 5 * c + 5] = (
                ch.omega_c, b0 if ch.b0 is None else ch.b0, *ch.observer_gains(dt))
        g[G_GFF] = float(self.ladrc.gravity_feedforward)
        g[G_TILTCOMP] = float(self.ladrc.tilt_compensation)
        g[G_PD_KP], g[G_PD_KD] = self.pd.kp, self.pd.kd
        g[G_PD_ERR] = float(self.pd.derivative == "error")
        wo = self.position.observer_omega_o
        if wo > 0 and self.kind in LESO_KINDS:
            g[G_POS_OBS] = 1.0
            g[G_POS_OBS + 1 : G_POS_OBS + 4] = observer_gains(wo, dt)
        if self.kind in _OWN_TABLES:  # (after the LADRC channels: a variant reads them)
            _OWN_TABLES[self.kind][0](getattr(self, self.kind), vehicle, dt, g)
        return g

    def check_rate(self, dt: float) -> None:
        """Raise ``ValueError("controller.<key>: ...")`` if this kind cannot run at
        sample time ``dt`` [s]."""
        if self.kind == "mpc":
            try:
                self.mpc.samples_per_solve(dt)
            except ValueError as exc:
                raise ValueError(f"controller.mpc.{exc}") from None

    def initial_state(self, x0: np.ndarray, g: np.ndarray) -> np.ndarray:
        """Controller states ``(M, N_CSTATE)`` of drones at rest at ``x0 (M, 12)`` flying
        this config with packed gains ``g (M, N_GAINS)``."""
        c = initial_controller_state(x0)
        if self.kind in _OWN_TABLES:
            _OWN_TABLES[self.kind][1](x0, g, c)
        return c


def _pack_mpc(gains: MpcGains, vehicle: Vehicle, dt: float, g: np.ndarray) -> None:
    g[..., G_MPC_EVERY] = gains.samples_per_solve(dt)


def _init_mpc(x0: np.ndarray, g: np.ndarray, c: np.ndarray) -> None:
    c[..., S_MPC_WAIT] = 0.0  # solve at the first sample
    c[..., S_MPC_ACC:S_MPC_ACC + 2] = 0.0


# A built-in kind with a table of its own: how it packs its gains and starts its state.
_OWN_TABLES: dict[str, tuple[Callable[..., None], Callable[..., None]]] = {
    "adaptive_ladrc": (pack_adaptive, init_adaptive),
    "scheduled_ladrc": (pack_scheduled, init_scheduled),
    "smc": (pack_smc, init_smc),
    "backstepping": (pack_backstepping, init_backstepping),
    "mpc": (_pack_mpc, _init_mpc),
}


def initial_controller_state(x0: np.ndarray) -> np.ndarray:
    """Controller states ``(..., N_CSTATE)`` for drones starting at rest at ``x0 (..., 12)``:
    each observer at its first measurement, no previous error (NaN)."""
    x0 = np.asarray(x0, dtype=np.float64)
    c = np.zeros((*x0.shape[:-1], N_CSTATE))
    for ch, col in enumerate((2, 6, 7, 8)):  # z, theta, phi, psi
        c[..., 3 * ch] = x0[..., col]
    c[..., S_PREV_ERR : S_PREV_ERR + 4] = np.nan
    c[..., S_POS_OBS] = x0[..., 0]
    c[..., S_POS_OBS + 3] = x0[..., 1]
    return c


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
