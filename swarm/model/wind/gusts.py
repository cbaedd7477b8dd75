"""Discrete 1-cosine gusts on travelling fronts.

A gust front travels horizontally along ``n`` (from ``heading_deg``) at speed ``c``; at
``(t, p)`` the distance into the gust is ``s = c (t - t0) - n . (p - p0)`` and the
velocity is ``(V_m / 2) (1 - cos(pi s / d_m)) d`` for ``0 <= s <= 2 d_m``, else zero,
with ``d`` the normalised ``direction``, ``V_m`` the amplitude and ``d_m`` the half-length.
Drones further along ``n`` meet it later. A gust ``from_origin`` starts at ``p0`` at ``t0``
(one thrown at a point, say): nothing blows upstream of ``p0`` (``n . (p - p0) < 0``), so
nothing blows anywhere before ``t0``. ``c`` defaults to ``mean_speed_mps`` (the mean
wind at ``ref_height_m``), or to :data:`DEFAULT_GUST_FRONT_SPEED_MPS` when that is zero.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from swarm.model.wind._checks import check_finite, check_vector3, fail
from swarm.model.wind.kernel import (
    G_FROM_ORIGIN,
    G_HX,
    G_HY,
    G_HZ,
    G_NX,
    G_NZ,
    G_OX,
    G_OZ,
    G_PI_OVER_D,
    G_SPEED,
    G_T0,
    G_TWO_D,
    GUST_COLUMNS,
)
from swarm.ranges import MAX_DRONE_ID, check_ranges, names_drone, spec

DEFAULT_GUST_FRONT_SPEED_MPS = 5.0  # gust front speed when unset and the mean wind is 0 [m/s]


@dataclass(frozen=True)
class GustConfig:
    """One discrete 1-cosine gust (see the module docstring for the formula)."""

    # Ranges: a small quadrotor's weather (fronts up to 100 m/s, peaks up to 50 m/s).
    start_s: float = spec(lo=-604800.0, hi=604800.0, unit="s",  # [s]
                          doc="time the front passes origin_m (before 0: already on its way)")
    origin_m: tuple[float, float, float] = spec(  # [m]
        (0.0, 0.0, 0.0), lo=-1e5, hi=1e5, unit="m", doc="where the front is at start_s")
    heading_deg: float = spec(0.0, lo=-360.0, hi=360.0, unit="deg",  # [deg]
                              doc="direction the front travels, from +x toward +y")
    speed_mps: float | None = spec(  # [m/s]
        None, lo=0.01, hi=100.0, unit="m/s",
        doc="front speed; unset: wind.mean_speed_mps, or 5 m/s if that is 0")
    amplitude_mps: float = spec(3.0, lo=0.0, hi=50.0, unit="m/s",  # V_m [m/s]
                                doc="V_m, peak gust velocity")
    direction: tuple[float, float, float] = spec(  # [-]
        (1.0, 0.0, 0.0), lo=-1000.0, hi=1000.0,
        doc="gust velocity direction (normalised, so only its direction matters)")
    half_length_m: float = spec(10.0, lo=0.1, hi=1e4, unit="m",  # d_m [m]
                                doc="d_m, half the gust length")
    drones: tuple[int, ...] = spec((), lo=0, hi=MAX_DRONE_ID,
                                   doc="the drone ids it hits; empty: every drone")
    from_origin: bool = spec(False, doc="the front starts at origin_m at start_s: no air "
                                        "upstream of origin_m, none before start_s")

    def __post_init__(self) -> None:
        check_finite("start_s", self.start_s)
        object.__setattr__(self, "origin_m", check_vector3("origin_m", self.origin_m))
        check_finite("heading_deg", self.heading_deg)
        if self.speed_mps is not None and check_finite("speed_mps", self.speed_mps) <= 0:
            fail("speed_mps", f"must be > 0 [m/s] or None, got {self.speed_mps!r}")
        if check_finite("amplitude_mps", self.amplitude_mps) < 0:
            fail("amplitude_mps", f"must be >= 0 [m/s], got {self.amplitude_mps!r}")
        direction = check_vector3("direction", self.direction)
        if math.hypot(*direction) == 0.0:
            fail("direction", f"must be a non-zero vector, got {self.direction!r}")
        object.__setattr__(self, "direction", direction)
        if check_finite("half_length_m", self.half_length_m) <= 0:
            fail("half_length_m", f"must be > 0 [m], got {self.half_length_m!r}")
        check_ranges(self)

    def covers(self, drone_id: int) -> bool:
        """Whether the gust hits drone ``drone_id``."""
        return names_drone(self.drones, drone_id)

    @property
    def unit_direction(self) -> tuple[float, float, float]:
        """The gust velocity direction, normalised [-]."""
        norm = math.hypot(*self.direction)
        x, y, z = (c / norm for c in self.direction)
        return (x, y, z)

    @property
    def travel_direction(self) -> tuple[float, float, float]:
        """Unit vector n the front travels along, horizontal [-]."""
        heading = math.radians(self.heading_deg)
        return (math.cos(heading), math.sin(heading), 0.0)


def front_speed_mps(gust: GustConfig, mean_speed_mps: float) -> float:
    """The front speed ``c``: the gust's own, else the mean wind, else the default [m/s]."""
    if gust.speed_mps is not None:
        return float(gust.speed_mps)
    if mean_speed_mps > 0:
        return float(mean_speed_mps)
    return DEFAULT_GUST_FRONT_SPEED_MPS


def pack_gusts(
    gusts: Sequence[GustConfig], mean_speed_mps: float
) -> tuple[np.ndarray, tuple[float, ...]]:
    """The gusts as the kernel reads them (layout in :mod:`swarm.model.wind.kernel`).

    Args:
        gusts: The gusts, G of them.
        mean_speed_mps: The mean wind at ref_height_m, the default front speed [m/s].

    Returns:
        The packed rows, shape (G, GUST_COLUMNS), and each front's speed ``c`` [m/s].
    """
    rows = np.empty((len(gusts), GUST_COLUMNS), dtype=np.float64)
    speeds = []
    for row, gust in zip(rows, gusts, strict=True):
        speed = front_speed_mps(gust, mean_speed_mps)
        speeds.append(speed)
        half = 0.5 * gust.amplitude_mps
        d = gust.unit_direction
        row[G_T0] = gust.start_s
        row[G_OX : G_OZ + 1] = gust.origin_m
        row[G_NX : G_NZ + 1] = gust.travel_direction
        row[G_SPEED] = speed
        row[G_HX] = half * d[0]
        row[G_HY] = half * d[1]
        row[G_HZ] = half * d[2]
        row[G_TWO_D] = 2.0 * gust.half_length_m
        row[G_PI_OVER_D] = math.pi / gust.half_length_m
        row[G_FROM_ORIGIN] = 1.0 if gust.from_origin else 0.0
    return rows, tuple(speeds)


def gusts_for(packed: np.ndarray, gusts: Sequence[GustConfig], drone_id: int) -> np.ndarray:
    """The packed gusts ``(G, GUST_COLUMNS)`` as drone ``drone_id`` meets them: a gust
    that names other drones (``drones``) is one no point is ever inside (its length
    negative), so the kernel adds nothing of it, and the rows keep their count."""
    out = np.array(packed)
    for row, gust in zip(out, gusts, strict=True):
        if not gust.covers(drone_id):
            row[G_TWO_D] = -1.0
    return out
