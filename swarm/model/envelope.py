"""The flight envelope: the states a drone may be in before it counts as crashed.

A drone whose state leaves it has crashed (or the simulation of it has diverged): the
engine stops stepping it, names it and the time, and keeps the data logged so far
(:mod:`swarm.engine.sim`); a drone process also tells its neighbours (``Flags.CRASHED``), which
drop it as they would a lost one. The checks run after every physics step, in the
compiled loop, so a NaN or a runaway state never reaches a log row or a metric.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from swarm.ranges import check_ranges, spec

BREACHES = ("", "the state is not finite", "it flipped past the tilt limit",
            "it hit the ground", "it ran away (speed)", "it ran away (distance)",
            "it spins too fast")
"""Why a drone left the envelope, by the code :func:`breach_kernel` returns (0: it did not)."""

class DivergenceError(RuntimeError):
    """A run stopped because a drone left its flight envelope; the commands raise it
    after writing what was logged, so that they exit non-zero with one line."""


# Packed envelope row (per scenario): cos(tilt limit), ground z, speed, distance, rate,
# and the pitch/roll below which the tilt cannot exceed the limit (no trigonometry then).
N_ENVELOPE = 6


@dataclass(frozen=True)
class Envelope:
    """Limits past which a drone has crashed. The defaults catch a flip and a diverged
    simulation, and no state a flying drone reaches (the paper has no ground)."""

    tilt_max_deg: float = spec(90.0, lo=1.0, hi=180.0, unit="deg",  # [deg]
                               doc="beyond this tilt it has flipped (90: upside down)")
    ground_z_m: float | None = spec(None, lo=-1e5, hi=1e5, unit="m",  # [m]
                                    doc="below this altitude it hit the ground; unset: "
                                        "no ground (the paper has none)")
    speed_max_mps: float = spec(100.0, lo=0.1, hi=1e4, unit="m/s",  # [m/s]
                                doc="faster than this it has run away")
    distance_max_m: float = spec(1e5, lo=1.0, hi=1e7, unit="m",  # [m]
                                 doc="farther than this from the origin it has run away")
    rate_max_rad_s: float = spec(200.0, lo=0.1, hi=1e5, unit="rad/s",  # [rad/s]
                                 doc="a body rate above this: it spins out of control")

    def __post_init__(self) -> None:
        check_ranges(self)

    @property
    def packed(self) -> np.ndarray:
        """``(N_ENVELOPE,)`` as :func:`breach_kernel` reads it."""
        ground = -math.inf if self.ground_z_m is None else self.ground_z_m
        c = math.cos(math.radians(self.tilt_max_deg))
        # cos(theta) cos(phi) >= cos(a)^2 while |theta|, |phi| <= a: the tilt stays
        # within the limit if cos(a)^2 >= c, i.e. a = acos(sqrt(c)) (for c >= 0).
        fast = math.acos(math.sqrt(c)) if c > 0 else math.radians(min(self.tilt_max_deg, 90))
        return np.array([c, ground, self.speed_max_mps, self.distance_max_m,
                         self.rate_max_rad_s, fast])


@numba.njit(cache=True, error_model="numpy")
def breach_kernel(x: np.ndarray, env: np.ndarray) -> int:
    """0 if state ``x (12,)`` is inside the packed envelope ``env``, else the code of the
    first limit it breaks (an index into :data:`BREACHES`)."""
    total = 0.0  # any NaN or infinity makes the sum so (inf - inf too)
    for k in range(12):
        total += x[k]
    if not math.isfinite(total):
        return 1
    if max(abs(x[6]), abs(x[7])) > env[5] and math.cos(x[6]) * math.cos(x[7]) < env[0]:
        return 2
    if x[2] < env[1]:
        return 3
    if x[3] * x[3] + x[4] * x[4] + x[5] * x[5] > env[2] * env[2]:
        return 4
    if x[0] * x[0] + x[1] * x[1] + x[2] * x[2] > env[3] * env[3]:
        return 5
    if max(abs(x[9]), abs(x[10]), abs(x[11])) > env[4]:
        return 6
    return 0
