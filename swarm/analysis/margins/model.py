"""Linear models of the four inner loops at hover: continuous, and exactly at the sample rate.

**Plants.** :mod:`swarm.model.dynamics` linearised at hover. The products of rates (inertia
coupling, the gyroscopic term) are second order, ``cos(theta) cos(phi)`` has zero slope
there and the hover thrust cancels gravity, so each channel is on its own::

    y'' = b u - a y'
    z      u1:  b = 1/m,   a = K6/m
    theta  u2:  b = 1/Ix,  a = l K1/Ix
    phi    u3:  b = 1/Iy,  a = l K2/Iy
    psi    u4:  b = 1/Iz,  a = l K3/Iz

with outputs ``[y, y']`` (the simulator measures the whole state). Optionally ahead of
it (neither is in the simulator): a delay ``tau_d`` on the input and a first-order motor
lag ``1 / (tau_m s + 1)`` (then a third state, the torque or thrust the motors give).

**Controllers**, as the simulator runs them, each a linear system from ``[r, y, y']`` to
``u`` (deviations from hover; the reference's derivatives are zero):

- ``ladrc``: continuous ``z' = (A - L C - B K) z + B wc^2 r + L y``,
  ``u = (wc^2 r - K z) / b0``, ``K = [wc^2, 2 wc, 1]``, ``L = [3 wo, 3 wo^2, wo^3]``.
  Discrete, the current observer of :mod:`swarm.control.ladrc` (``correct_kernel``,
  ``law_kernel``, ``predict_kernel``) on the predicted estimate ``z-``::

      correct  z+ = (I - Lc C) z- + Lc y_k                 Lc = [l1, l2, l3]
      law      u_k = (wc^2 r_k - K z+) / b0
      predict  z-_{k+1} = Phi z+ + G b0 u_k = (Phi - G K) z+ + G wc^2 r_k
               Phi = [[1, T, T^2/2], [0, 1, T], [0, 0, 1]],  G = [T^2/2, T, 0]

  so ``A = (Phi - G K)(I - Lc C)``, ``B_y = (Phi - G K) Lc``, ``B_r = G wc^2``,
  ``C = -K (I - Lc C) / b0``, ``D_y = -K Lc / b0``, ``D_r = wc^2 / b0``: the current
  observer feeds ``y_k`` through to ``u_k``.
- ``pd`` (compensated): ``u = (kp e + kd e' + a y') / b``, ``e = r - y``, the drag
  cancelled with the measured rate. On the measurement (``derivative = "measurement"``)
  ``e' = -y'``, a static law. On the error (the default) the simulator differences it,
  ``e'_k = (e_k - e_{k-1}) / T`` (0 at the first sample): one state, ``e_{k-1}``. Its
  continuous model is the measurement form (the two differ only in the reference path).
- ``smc`` inside its boundary layer: ``u = (lambda e' + (k/phi_b + eta) s + a y') / b``,
  ``s = e' + lambda e``: static, ``kp = G lambda``, ``kd = lambda + G``,
  ``G = k/phi_b + eta``.
- ``backstepping`` on the nominal model: ``kp = 1 + c1 c2``, ``kd = c1 + c2``, static.

A static law is the same at the sample rate and in continuous time; sampled, its input
is held (zero-order hold) like every other kind's.

**Discretisation.** The plant with its motor lag by zero-order hold at ``T`` (what the
simulator's RK4 integrates between samples, the input held); a delay ``tau_d = n T +
tau'`` (``0 <= tau' < T``) exactly, by the modified z-transform::

    x_{k+1} = Phi x_k + G0 u_{k-n} + G1 u_{k-n-1}
    G0 = int_0^{T - tau'} e^{A s} ds B,   G1 = e^{A (T - tau')} int_0^{tau'} e^{A s} ds B

with the past inputs as extra states. In continuous time the delay is a 3rd-order Pade
approximant (as in :mod:`swarm.analysis.margins.roll`' roll block).

**Loop** broken at the plant input, negative feedback: ``L = -K_y P`` (``K_y`` the
controller from ``[y, y']``), SISO.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Literal

import control as ct
import numpy as np
from scipy.linalg import expm

from swarm.control.config import ControllerConfig
from swarm.control.ladrc import LadrcGains, observer_gains

Channel = Literal["roll", "pitch", "yaw", "z"]
CHANNELS: tuple[Channel, ...] = ("roll", "pitch", "yaw", "z")
# Kinds with a linearisation of their own; the others fly one of these inner loops.
LINEAR_KINDS = ("ladrc", "pd", "smc", "backstepping")
SAME_AS = {
    "adaptive_ladrc": ("ladrc", "at its nominal gains (b0 = the vehicle's) and with the "
                       "adaptation frozen; gamma_attitude defaults to 0, so its attitude "
                       "loops are LADRC's bit for bit; altitude's gamma_z adds a slow "
                       "(1/gamma_z) loop this model leaves out"),
    "scheduled_ladrc": ("ladrc", "in hover mode (the default hover scales are 1: the "
                        "[controller.ladrc] bandwidths)"),
    "mpc": ("ladrc", "an outer-loop kind: its inner loops are the LADRC ones"),
}
# The channel's input slot u1..u4, LADRC channel index, drag slot K1..K6, state column.
_SLOT = {"z": (0, 5, 2), "pitch": (1, 0, 6), "roll": (2, 1, 7), "yaw": (3, 2, 8)}
_GROUP = {"z": "z", "pitch": "tilt", "roll": "tilt", "yaw": "psi"}  # SMC/backstepping
PADE_ORDER = 3


@dataclass(frozen=True)
class ChannelPlant:
    """One channel at hover: ``y'' = b u - a y'``."""

    b: float  # input gain [1/kg] or [1/(kg m^2)]
    a: float  # drag [1/s]
    column: int  # the channel's column in the 12-state (swarm.model.dynamics)


def channel_plant(scenario_vehicle, channel: Channel) -> ChannelPlant:
    """The channel's plant from a :class:`swarm.model.dynamics.Vehicle`."""
    v = scenario_vehicle
    _, drag_slot, column = _SLOT[channel]
    if channel == "z":
        return ChannelPlant(1.0 / v.mass_kg, v.drag[5] / v.mass_kg, column)
    inertia = v.inertia_kg_m2[("pitch", "roll", "yaw").index(channel)]
    return ChannelPlant(1.0 / inertia, v.arm_m * v.drag[drag_slot] / inertia, column)


def _plant_matrices(p: ChannelPlant, motor_tau_s: float) -> tuple[np.ndarray, ...]:
    """``(A, B, C)`` of the plant (and motor lag if ``motor_tau_s > 0``), outputs y, y'."""
    if motor_tau_s <= 0:
        return (np.array([[0.0, 1.0], [0.0, -p.a]]), np.array([[0.0], [p.b]]), np.eye(2))
    a = np.array([[0.0, 1.0, 0.0], [0.0, -p.a, p.b], [0.0, 0.0, -1.0 / motor_tau_s]])
    return a, np.array([[0.0], [0.0], [1.0 / motor_tau_s]]), np.eye(2, 3)


def _int_expm(a: np.ndarray, b: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """``(e^{A h}, int_0^h e^{A s} ds B)`` from one exponential of ``[[A, B], [0, 0]] h``."""
    n, m = b.shape
    big = np.zeros((n + m, n + m))
    big[:n, :n], big[:n, n:] = a, b
    e = expm(big * h)
    return e[:n, :n], e[:n, n:]


def zoh_with_delay(a: np.ndarray, b: np.ndarray, c: np.ndarray, dt: float,
                   delay_s: float) -> ct.StateSpace:
    """The plant ``(A, B, C)`` sampled at ``dt`` [s] by zero-order hold with an input delay
    ``delay_s`` [s], exactly (the module docstring's equations); single input."""
    if delay_s < 0:
        raise ValueError(f"delay_s: must be >= 0, got {delay_s}")
    n_whole = math.floor(delay_s / dt + 1e-9)
    frac = max(delay_s - n_whole * dt, 0.0)
    if frac < 1e-12 * dt:
        frac = 0.0
    phi, g_full = _int_expm(a, b, dt)
    if frac == 0.0:
        g0, g1 = g_full, np.zeros_like(g_full)
    else:
        e_rest, g0 = _int_expm(a, b, dt - frac)
        _, g_frac = _int_expm(a, b, frac)
        g1 = e_rest @ g_frac
    nx = a.shape[0]
    nbuf = n_whole + (1 if frac > 0 else 0)  # w_j = u_{k-j}, j = 1 .. nbuf
    ad = np.zeros((nx + nbuf, nx + nbuf))
    bd = np.zeros((nx + nbuf, 1))
    ad[:nx, :nx] = phi

    def feed(j: int, gain: np.ndarray) -> None:  # the term gain u_{k-j}
        if j == 0:
            bd[:nx] += gain
        else:
            ad[:nx, nx + j - 1: nx + j] += gain

    feed(n_whole, g0)
    if frac > 0:
        feed(n_whole + 1, g1)
    if nbuf:
        bd[nx, 0] = 1.0  # w_1 <- u_k, w_j <- w_{j-1}
        for j in range(1, nbuf):
            ad[nx + j, nx + j - 1] = 1.0
    cd = np.hstack([c, np.zeros((c.shape[0], nbuf))])
    return ct.ss(ad, bd, cd, np.zeros((c.shape[0], 1)), dt)


def plant_model(p: ChannelPlant, dt: float | None, delay_s: float = 0.0,
                motor_tau_s: float = 0.0) -> ct.StateSpace:
    """From ``u`` to ``[y, y']``: continuous (``dt=None``, the delay as a Pade
    approximant) or sampled at ``dt`` [s] (exactly)."""
    a, b, c = _plant_matrices(p, motor_tau_s)
    if dt is not None:
        return zoh_with_delay(a, b, c, dt, delay_s)
    sys = ct.ss(a, b, c, np.zeros((2, 1)))
    if delay_s > 0:
        sys = sys * ct.ss(ct.tf(*ct.pade(delay_s, PADE_ORDER)))
    return sys


@dataclass(frozen=True)
class LinearController:
    """A kind's inner loop as a linear system from ``[r, y, y']`` to ``u``."""

    sys: ct.StateSpace
    x0_per_r: np.ndarray  # its state in the simulator's first sample, per unit step of r
    gains: dict  # what it was built from (for the report)


def _static(kp: float, kd: float, p: ChannelPlant, dt: float | None,
            gains: dict) -> LinearController:
    d = np.array([[kp, -kp, p.a - kd]]) / p.b
    sys = ct.ss(np.zeros((0, 0)), np.zeros((0, 3)), np.zeros((1, 0)), d, 0 if dt is None else dt)
    return LinearController(sys, np.zeros(0), gains)


def ladrc_model(g: LadrcGains, b0: float, dt: float | None) -> LinearController:
    """The LESO + law (the module docstring's equations); ``dt=None``: continuous."""
    wc, wo = g.omega_c, g.omega_o
    k = np.array([[wc**2, 2 * wc, 1.0]])
    c1 = np.array([[1.0, 0.0, 0.0]])
    gains = {"omega_c": wc, "omega_o": wo, "b0": b0}
    if dt is None:
        a = np.diag([1.0, 1.0], 1)
        lg = np.array([[3 * wo], [3 * wo**2], [wo**3]])
        bb = np.array([[0.0], [1.0], [0.0]])
        ac = a - lg @ c1 - bb @ k
        bc = np.hstack([bb * wc**2, lg, np.zeros((3, 1))])
        cc, dc = -k / b0, np.array([[wc**2 / b0, 0.0, 0.0]])
        return LinearController(ct.ss(ac, bc, cc, dc), np.zeros(3), gains)
    lc = np.array(observer_gains(wo, dt)).reshape(3, 1)
    phi = np.array([[1.0, dt, dt * dt / 2], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    gam = np.array([[dt * dt / 2], [dt], [0.0]])
    corr = np.eye(3) - lc @ c1
    pk = phi - gam @ k
    bc = np.hstack([gam * wc**2, pk @ lc, np.zeros((3, 1))])
    dc = np.array([[wc**2 / b0, float(-(k @ lc)[0, 0]) / b0, 0.0]])
    return LinearController(ct.ss(pk @ corr, bc, -k @ corr / b0, dc, dt), np.zeros(3),
                            gains)


def pd_model(kp: float, kd: float, on_error: bool, p: ChannelPlant,
             dt: float | None) -> LinearController:
    """The compensated PD; on the error and sampled: the backward difference."""
    gains = {"kp": kp, "kd": kd, "derivative": "error" if on_error else "measurement"}
    if dt is None or not on_error:
        return _static(kp, kd, p, dt, gains)
    # state e_{k-1}; u = (kp e + kd (e - e_{k-1}) / T + a y') / b
    kk = kp + kd / dt
    d = np.array([[kk, -kk, p.a]]) / p.b
    sys = ct.ss([[0.0]], [[1.0, -1.0, 0.0]], [[-kd / dt / p.b]], d, dt)
    return LinearController(sys, np.array([1.0]), gains)  # (no previous error: e_{-1} = e_0)


def controller_model(cfg: ControllerConfig, kind: str, channel: Channel, vehicle,
                     dt: float | None) -> LinearController:
    """``kind``'s inner loop of ``channel`` from the scenario's controller table."""
    p = channel_plant(vehicle, channel)
    if kind in SAME_AS:
        kind = SAME_AS[kind][0]
    if kind == "ladrc":
        g = cfg.ladrc.channels()[_SLOT[channel][0]]
        return ladrc_model(g, p.b if g.b0 is None else g.b0, dt)
    if kind == "pd":
        return pd_model(cfg.pd.kp, cfg.pd.kd, cfg.pd.derivative == "error", p, dt)
    grp = _GROUP[channel]
    if kind == "smc":
        s = cfg.smc
        lam, k, layer, eta = (getattr(s, f"{n}_{grp}") for n in ("lambda", "k", "layer", "eta"))
        big = k / layer + eta
        return _static(big * lam, lam + big, p, dt,
                       {"lambda": lam, "k_over_layer_plus_eta": big})
    if kind == "backstepping":
        c1, c2 = getattr(cfg.backstepping, f"c1_{grp}"), getattr(cfg.backstepping, f"c2_{grp}")
        return _static(1.0 + c1 * c2, c1 + c2, p, dt, {"c1": c1, "c2": c2})
    raise ValueError(f"kind: {kind!r} has no linearisation (one of "
                     f"{', '.join((*LINEAR_KINDS, *SAME_AS))})")


def open_loop(ctrl: LinearController, plant: ct.StateSpace) -> ct.StateSpace:
    """``L = -K_y P`` at the plant input (SISO)."""
    s = ctrl.sys
    k_y = ct.ss(s.A, s.B[:, 1:], s.C, s.D[:, 1:], s.dt)
    return -(k_y * plant)


def closed_loop(ctrl: LinearController, plant: ct.StateSpace) -> ct.StateSpace:
    """From ``r`` to ``y``; states: the plant's, then the controller's."""
    s, p = ctrl.sys, plant
    cp = p.C
    dy, dr = s.D[:, 1:], s.D[:, :1]
    a = np.block([[p.A + p.B @ dy @ cp, p.B @ s.C], [s.B[:, 1:] @ cp, s.A]])
    b = np.vstack([p.B @ dr, s.B[:, :1]])
    c = np.hstack([cp[:1], np.zeros((1, s.nstates))])
    return ct.ss(a, b, c, 0.0, p.dt)


def linear_step(cfg: ControllerConfig, kind: str, channel: Channel, vehicle, dt: float,
                step: float, duration_s: float) -> tuple[np.ndarray, np.ndarray]:
    """``(t (n,), y (n,))``: the discrete linear model's response to a step ``step`` of
    the channel's target at ``t = 0`` from rest (no delay, no motor lag: as simulated)."""
    ctrl = controller_model(cfg, kind, channel, vehicle, dt)
    plant = plant_model(channel_plant(vehicle, channel), dt)
    cl = closed_loop(ctrl, plant)
    n = round(duration_s / dt)
    t = np.arange(n) * dt
    x0 = np.concatenate([np.zeros(plant.nstates), ctrl.x0_per_r * step])
    resp = ct.forced_response(cl, t, np.full(n, step), X0=x0)
    return t, np.asarray(resp.outputs).reshape(-1)


def simulated_step(cfg: ControllerConfig, kind: str, channel: Channel, vehicle, dt: float,
                   step: float, duration_s: float,
                   altitude_m: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """``(t (n,), y (n,))``: the same step flown by the simulator's own kernels
    (:func:`swarm.control.cascade.cascade_kernel`, allocation, mixer, RK4 at ``dt``), from
    hover at ``altitude_m``. An attitude step is the attitude command
    (``CMD_ATTITUDE``, thrust ``m g``); the altitude step is a step of the reference."""
    from swarm.control.cascade import cascade_kernel
    from swarm.control.layout import (
        CMD_ATTITUDE,
        G_COMMAND,
        N_REF,
        S_CMD,
        TARGET,
    )
    from swarm.model.dynamics import rk4_kernel

    cfg = dataclasses.replace(cfg, kind=kind)
    g = cfg.packed(vehicle, dt)
    p = vehicle.packed
    x = np.zeros(12)
    x[2] = altitude_m
    c = cfg.initial_state(x[None], g[None])[0]
    ref = np.zeros(N_REF)
    ref[2] = altitude_m
    column = _SLOT[channel][2]
    if channel == "z":
        ref[2] += step
    else:
        g[G_COMMAND] = CMD_ATTITUDE
        c[S_CMD] = vehicle.hover_thrust_n
        c[S_CMD + 1 + ("pitch", "roll", "yaw").index(channel)] = step
    w, u, d, tgt = np.empty(4), np.empty(4), np.empty(4), np.empty(TARGET)
    wind, accel, work = np.zeros(3), np.zeros(3), np.empty((5, 12))
    n = round(duration_s / dt)
    y = np.empty(n)
    for k in range(n):
        y[k] = x[column] - (altitude_m if channel == "z" else 0.0)
        cascade_kernel(x, ref, c, g, p, dt, w, u, d, tgt)
        rk4_kernel(x, w, p, wind, accel, dt, work)
    return np.arange(n) * dt, y
