"""The mean wind ``U(h) e1`` and its shear profile with altitude.

The mean wind blows along ``e1`` (toward ``direction_deg``, see :mod:`swarm.model.wind`) with a
speed that depends only on the altitude ``h = z`` [m]. ``h`` is clamped so that a drone
on the ground is finite:

* ``none``: ``U(h) = u_ref``;
* ``power``: ``U(h) = u_ref (max(h, 0.1 m) / h_ref)^alpha``;
* ``log`` (MIL-F-8785C): ``U(h) = u_ref ln(max(h, z0) / z0) / ln(h_ref / z0)``, which is
  zero at and below the roughness height ``z0``.

``u_ref`` is ``mean_speed_mps``, the speed at ``h_ref = ref_height_m``. One kernel
evaluates it, from the packed parameters (:func:`swarm.model.wind.kernel.mean_speed_kernel`),
at each drone and at the altitude the turbulence is advected at; this module says which
profiles there are and the constants it packs.
"""

from __future__ import annotations

import math
import typing
from typing import Literal, Protocol

Shear = Literal["none", "power", "log"]  # WindConfig.shear
SHEAR_MODELS: tuple[Shear, ...] = typing.get_args(Shear)
POWER_LAW_MIN_ALTITUDE_M = 0.1  # altitude clamp for the power-law profile [m]


class WindConfig(Protocol):
    """The keys of :class:`swarm.model.wind.WindConfig` the profile reads."""

    @property
    def shear(self) -> str: ...
    @property
    def mean_speed_mps(self) -> float: ...
    @property
    def ref_height_m(self) -> float: ...
    @property
    def shear_exponent(self) -> float: ...
    @property
    def roughness_m(self) -> float: ...


def min_altitude_m(config: WindConfig) -> float:
    """The altitude clamp of the config's profile: 0, 0.1 m (power) or ``z0`` (log) [m]."""
    if config.shear == "power":
        return POWER_LAW_MIN_ALTITUDE_M
    if config.shear == "log":
        return config.roughness_m
    return 0.0


def inverse_log_ratio(config: WindConfig) -> float:
    """``1 / ln(h_ref / z0)`` for the log profile, else 0 [-].

    Only the log profile uses it, and ``z0 < h_ref`` is checked only there.
    """
    if config.shear == "log":
        return 1.0 / math.log(config.ref_height_m / config.roughness_m)
    return 0.0
