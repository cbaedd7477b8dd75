"""What a scenario's ``[controller]`` says, as frozen dataclasses, and how it is packed
for the kernels: the outer loop's gains (:class:`PositionGains`), the LADRC channels
(:class:`LadrcSet`), each built-in kind's table and :class:`ControllerConfig`, which holds
them all.

The built-in kinds are one table, :data:`BUILTIN_KINDS`: each one's kernel code, the
class of its ``[controller.<kind>]`` table, whether it has LESOs, and how it packs its own
gains and starts its own state. :meth:`ControllerConfig.packed` and
:meth:`ControllerConfig.initial_state` read the table, and a test checks that
:class:`ControllerConfig` has a field for every row and the cascade's kernel a branch.
The kernels themselves (:mod:`swarm.control.cascade` and the kinds' modules) import
nothing from here.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from swarm.control import kinds
from swarm.control.adaptive import AdaptiveGains, init_adaptive, pack_adaptive
from swarm.control.backstepping import (
    BacksteppingGains,
    init_backstepping,
    pack_backstepping,
)
from swarm.control.ladrc import LadrcGains, observer_gains
from swarm.control.layout import (
    G_CH,
    G_GFF,
    G_KIND,
    G_PD_ERR,
    G_PD_KD,
    G_PD_KP,
    G_POS_KD,
    G_POS_KP,
    G_POS_OBS,
    G_TILT,
    G_TILTCOMP,
    N_CSTATE,
    N_GAINS,
    S_POS_OBS,
    S_PREV_ERR,
    X_PHI,
    X_PSI,
    X_THETA,
    X_X,
    X_Y,
    X_Z,
)
from swarm.control.mpc import MpcGains, init_mpc, pack_mpc
from swarm.control.pd import PdGains
from swarm.control.scheduled import ScheduleGains, init_scheduled, pack_scheduled
from swarm.control.smc import SmcGains, init_smc, pack_smc
from swarm.model.dynamics import Vehicle
from swarm.ranges import check_ranges, spec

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
    # Used by the kinds with LESOs only (the PD baseline has no observer).
    observer_omega_o: float = spec(0.0, lo=0.0, hi=500.0, unit="rad/s",  # [rad/s]
                                   doc="bandwidth of a LESO on x and y that cancels the "
                                       "horizontal disturbance (not in the paper; 0: "
                                       "off; LADRC only)")

    def __post_init__(self) -> None:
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
class BuiltinKind:
    """A row of :data:`BUILTIN_KINDS`."""

    name: str  # controller.kind, and the ControllerConfig field of its table
    code: int  # the kernel's dispatch code (kinds.K_*)
    params: type  # the class of its [controller.<name>] table
    observer: bool  # it has LESOs (so it may use the position observer)
    # Its own gains written after the common head (g), its own state started (c):
    pack: Callable[[Any, Vehicle, float, np.ndarray], None] | None = None
    init: Callable[[np.ndarray, np.ndarray, np.ndarray], None] | None = None


BUILTIN_KINDS = (
    BuiltinKind("ladrc", kinds.K_LADRC, LadrcSet, observer=True),
    BuiltinKind("pd", kinds.K_PD, PdGains, observer=False),
    # (adaptive_ladrc, scheduled_ladrc and mpc fly [controller.ladrc]'s channels too)
    BuiltinKind("adaptive_ladrc", kinds.K_ADAPTIVE, AdaptiveGains, True,
                pack_adaptive, init_adaptive),
    BuiltinKind("scheduled_ladrc", kinds.K_SCHEDULED, ScheduleGains, True,
                pack_scheduled, init_scheduled),
    BuiltinKind("smc", kinds.K_SMC, SmcGains, False, pack_smc, init_smc),
    BuiltinKind("backstepping", kinds.K_BACKSTEPPING, BacksteppingGains, False,
                pack_backstepping, init_backstepping),
    BuiltinKind("mpc", kinds.K_MPC, MpcGains, True, pack_mpc, init_mpc),
)
"""The built-in kinds, in the order of :data:`swarm.control.kinds.BUILTIN` (their codes)."""
BY_NAME = {k.name: k for k in BUILTIN_KINDS}
LESO_KINDS = tuple(k.name for k in BUILTIN_KINDS if k.observer)
"""The kinds with observers, which can use the position observer."""


@dataclass(frozen=True)
class ControllerConfig:
    """Everything one drone's flight controller needs."""

    kind: str = spec("ladrc", doc="the flight controller: one of "
                     f"{', '.join(kinds.BUILTIN)}, or a kind a user registered "
                     "(swarm.control.kinds.register; its table: [controller.<kind>])")
    position: PositionGains = field(default_factory=PositionGains)
    # One table per built-in kind (BUILTIN_KINDS), named as the kind:
    ladrc: LadrcSet = field(default_factory=LadrcSet)
    pd: PdGains = field(default_factory=PdGains)
    adaptive_ladrc: AdaptiveGains = field(default_factory=AdaptiveGains)
    scheduled_ladrc: ScheduleGains = field(default_factory=ScheduleGains)
    smc: SmcGains = field(default_factory=SmcGains)
    backstepping: BacksteppingGains = field(default_factory=BacksteppingGains)
    mpc: MpcGains = field(default_factory=MpcGains)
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
        own = BY_NAME.get(self.kind)
        if own is not None and own.pack is not None:  # (after the LADRC channels: a
            own.pack(getattr(self, self.kind), vehicle, dt, g)  # variant reads them)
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
        own = BY_NAME.get(self.kind)
        if own is not None and own.init is not None:
            own.init(x0, g, c)
        return c


def initial_controller_state(x0: np.ndarray) -> np.ndarray:
    """Controller states ``(..., N_CSTATE)`` for drones starting at rest at ``x0 (..., 12)``:
    each observer at its first measurement, no previous error (NaN)."""
    x0 = np.asarray(x0, dtype=np.float64)
    c = np.zeros((*x0.shape[:-1], N_CSTATE))
    for ch, col in enumerate((X_Z, X_THETA, X_PHI, X_PSI)):
        c[..., 3 * ch] = x0[..., col]
    c[..., S_PREV_ERR : S_PREV_ERR + 4] = np.nan
    c[..., S_POS_OBS] = x0[..., X_X]
    c[..., S_POS_OBS + 3] = x0[..., X_Y]
    return c
