"""The shared field object: ``WindField(config, seed)`` and its packed arrays.

:class:`WindField` draws the turbulence's modes (:mod:`swarm.model.wind.modes`), packs the
mean wind, the modes and the gusts into the three arrays that
:func:`~swarm.model.wind.kernel.wind_kernel` reads (layout in :mod:`swarm.model.wind.kernel`), and
evaluates the field at points by calling that kernel, the field's only implementation,
so numpy and JIT paths agree.

Determinism: the same ``(config, seed)`` gives bit-identical packed arrays in every
process on the same machine and numpy build (across machines, to rounding).
"""

from __future__ import annotations

import math

import numpy as np

from swarm.model.wind._checks import fail
from swarm.model.wind.config import WindConfig
from swarm.model.wind.gusts import pack_gusts
from swarm.model.wind.kernel import (
    N_PARAMS,
    P_ADV_X,
    P_ADV_Y,
    P_ALPHA,
    P_E1X,
    P_E1Y,
    P_H_MIN,
    P_H_REF,
    P_INV_LOG_REF,
    P_LAYOUT,
    P_SHEAR,
    P_SPEED,
    P_Z0,
    PACK_LAYOUT_VERSION,
    SHEAR_LOG,
    SHEAR_NONE,
    SHEAR_POWER,
    SOURCE_ALL,
    SOURCE_GUSTS,
    SOURCE_MEAN,
    SOURCE_TURBULENCE,
    mean_speed_kernel,
    velocity_batch,
)
from swarm.model.wind.modes import draw_modes, turbulence_covariance
from swarm.model.wind.shear import SHEAR_MODELS, inverse_log_ratio, min_altitude_m
from swarm.model.wind.spectra import DrydenParameters, dryden_parameters

# params[P_SHEAR] of each of WindConfig's shear choices (swarm.model.wind.shear.SHEAR_MODELS).
_SHEAR_CODE = {"none": SHEAR_NONE, "power": SHEAR_POWER, "log": SHEAR_LOG}
assert tuple(_SHEAR_CODE) == SHEAR_MODELS, "a shear choice without a kernel code"


def _readonly(array: np.ndarray) -> np.ndarray:
    array = np.ascontiguousarray(array, dtype=np.float64)
    array.setflags(write=False)
    return array


class WindField:
    """The shared field. Same (config, seed) -> bit-identical field in every process.

    Attributes:
        config: The configuration.
        seed: The seed of the turbulence draws.
        dryden: Intensities and lengths, or None when turbulence is off.
        gust_speeds: Each gust front's speed ``c`` [m/s].
    """

    def __init__(self, config: WindConfig, seed: int) -> None:
        if not isinstance(config, WindConfig):
            raise TypeError(f"config: expected a WindConfig, got {type(config).__name__}")
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            fail("seed", f"expected a non-negative integer, got {seed!r}")
        self.config = config
        self.seed = int(seed)
        psi = math.radians(config.direction_deg)
        e1 = np.array([math.cos(psi), math.sin(psi), 0.0])
        e2 = np.array([-math.sin(psi), math.cos(psi), 0.0])
        e3 = np.array([0.0, 0.0, 1.0])
        self._axes = np.stack([e1, e2, e3])  # rows: along, across, vertical

        params = np.empty(N_PARAMS)
        params[P_E1X] = e1[0]
        params[P_E1Y] = e1[1]
        params[P_SPEED] = config.mean_speed_mps
        params[P_SHEAR] = _SHEAR_CODE[config.shear]
        params[P_H_REF] = config.ref_height_m
        params[P_ALPHA] = config.shear_exponent
        params[P_Z0] = config.roughness_m
        params[P_H_MIN] = min_altitude_m(config)
        params[P_INV_LOG_REF] = inverse_log_ratio(config)
        if config.advection_speed_mps is not None:
            adv_speed = float(config.advection_speed_mps)
        else:  # (the kernel's own profile, at the turbulence's altitude)
            adv_speed = float(mean_speed_kernel(config.turbulence_altitude_m, params))
        self._advection = _readonly(adv_speed * e1)

        self.dryden: DrydenParameters | None = None
        if config.turbulence == "dryden":
            self.dryden = dryden_parameters(
                config.turbulence_altitude_m, config.w20_mps, config.standard
            )
        modes = draw_modes(self.dryden, config.n_modes, self.seed, self._axes)

        params[P_ADV_X] = self._advection[0]
        params[P_ADV_Y] = self._advection[1]
        params[P_LAYOUT] = PACK_LAYOUT_VERSION

        gusts, speeds = pack_gusts(config.gusts, config.mean_speed_mps)
        self.gust_speeds: tuple[float, ...] = speeds
        self._packed = (_readonly(params), _readonly(modes), _readonly(gusts))

    @property
    def packed(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Packed (params (N_PARAMS,), modes (5, 3 M), gusts (G, 13)) for ``wind_kernel``.

        Float64, C-contiguous, read-only; the same objects on every access. The layout is
        documented at the top of :mod:`swarm.model.wind.kernel`.
        """
        return self._packed

    @property
    def advection_velocity(self) -> np.ndarray:
        """The turbulence advection velocity U_adv, shape (3,) [m/s] (read-only)."""
        return self._advection

    @property
    def axes(self) -> np.ndarray:
        """Rows e1 (along wind), e2 (across), e3 (up) in the inertial frame, shape (3, 3)."""
        return self._axes.copy()

    def _evaluate(self, t: float, positions: np.ndarray, which: int) -> np.ndarray:
        pos = np.asarray(positions, dtype=np.float64)
        if pos.shape[-1:] != (3,):
            raise ValueError(f"positions: expected shape (3,) or (N, 3), got {pos.shape}")
        flat = np.ascontiguousarray(pos.reshape(-1, 3))
        out = np.empty_like(flat)
        params, modes, gusts = self._packed
        velocity_batch(float(t), flat, params, modes, gusts, which, out)
        return out.reshape(pos.shape)

    def velocity(self, t: float, positions: np.ndarray) -> np.ndarray:
        """Air velocity, all sources summed.

        Args:
            t: Time [s].
            positions: Points, shape (3,) or (N, 3) (any leading shape) [m].

        Returns:
            Air velocity, same shape as ``positions`` [m/s].
        """
        return self._evaluate(t, positions, SOURCE_ALL)

    def mean(self, positions: np.ndarray) -> np.ndarray:
        """Mean wind with shear, same shape as ``positions`` (3,) or (N, 3) [m/s]."""
        return self._evaluate(0.0, positions, SOURCE_MEAN)

    def turbulence(self, t: float, positions: np.ndarray) -> np.ndarray:
        """Turbulence, same shape as ``positions`` (3,) or (N, 3) [m/s]."""
        return self._evaluate(t, positions, SOURCE_TURBULENCE)

    def gusts(self, t: float, positions: np.ndarray) -> np.ndarray:
        """Discrete gusts, same shape as ``positions`` (3,) or (N, 3) [m/s]."""
        return self._evaluate(t, positions, SOURCE_GUSTS)

    def turbulence_covariance(self, separation: np.ndarray) -> np.ndarray:
        """Model covariance of the (u, v, w) turbulence components at a separation.

        ``R_c(r) = sigma_c^2 rho_c1(r1) rho_c2(r2) rho_c3(r3)`` with ``rho = f`` on the
        component's own axis and ``g`` on the others (:mod:`swarm.model.wind.modes`).

        Args:
            separation: Separation vectors in the inertial frame, shape (..., 3) [m].

        Returns:
            Covariances of (u, v, w), shape (..., 3) [(m/s)^2]; zeros if turbulence is off.
        """
        return turbulence_covariance(self.dryden, self._axes, separation)
