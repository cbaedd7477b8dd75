"""The wind's configuration, the scenario's ``[wind]`` table: what the field is made of.

The choices of ``shear``, ``turbulence`` and ``standard`` are the ``Literal`` types of
the modules that implement them (:data:`~swarm.model.wind.shear.Shear`,
:data:`~swarm.model.wind.spectra.Turbulence`,
:data:`~swarm.model.wind.spectra.DrydenStandard`): each is named once, and ``swarm
check``, the scenario documentation and :func:`swarm.ranges.check_ranges` read it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarm.model.wind._checks import fail
from swarm.model.wind.gusts import GustConfig
from swarm.model.wind.shear import Shear
from swarm.model.wind.spectra import DrydenStandard, Turbulence
from swarm.ranges import check_ranges, spec


@dataclass(frozen=True)
class WindConfig:
    """The whole wind field: mean wind, shear, turbulence and gusts."""

    # Ranges: beyond 50 m/s of wind (a hurricane is 33) no small quadrotor flies.
    mean_speed_mps: float = spec(0.0, lo=0.0, hi=50.0, unit="m/s",  # [m/s]
                                 doc="mean wind at ref_height_m")
    direction_deg: float = spec(0.0, lo=-360.0, hi=360.0, unit="deg",  # [deg]
                                doc="direction the wind blows TOWARD, from +x toward +y")
    shear: Shear = spec("none", doc="mean-wind profile with altitude")
    ref_height_m: float = spec(6.096, lo=0.1, hi=1e4, unit="m",  # [m]
                               doc="height where the mean speed is mean_speed_mps (20 ft)")
    shear_exponent: float = spec(1 / 7, lo=0.0, hi=1.0,  # power-law alpha [-]
                                 doc="power-law alpha")
    roughness_m: float = spec(0.046, lo=1e-5, hi=10.0, unit="m",  # z0 [m]
                              doc="log-profile z0 (open water 2e-4, city centre 2)")
    turbulence: Turbulence = spec("none", doc="turbulence model")
    standard: DrydenStandard = spec("MIL-F-8785C",
                                    doc="which Dryden standard the length scales follow")
    w20_mps: float = spec(0.0, lo=0.0, hi=50.0, unit="m/s",  # [m/s]
                          doc="wind speed at 20 ft setting the intensities, 0 = none "
                              "(severe: 15)")
    turbulence_altitude_m: float = spec(5.0, lo=0.1, hi=1e4, unit="m",  # [m]
                                        doc="altitude of the intensities and length scales")
    # Each mode is a cosine per drone per step: 4096 of them is already slow.
    n_modes: int = spec(64, lo=1, hi=4096,  # [-]
                        doc="Fourier modes per turbulence component")
    advection_speed_mps: float | None = spec(  # [m/s]
        None, lo=0.0, hi=100.0, unit="m/s",
        doc="turbulence advection; unset: the mean wind at turbulence_altitude_m")
    # The drone feels nothing of the field above a few Hz (its mass integrates the drag
    # twice), and the mode sum is most of a windy tick: held 10 ticks at 1 kHz, it moves
    # no figure of ours by a millimetre (tests/test_wind_sampling.py measures it).
    sample_hz: float = spec(100.0, lo=1e-3, hi=1e6, unit="Hz",  # [Hz]
                            doc="how often the air velocity at each drone is sampled, "
                                "held between samples; divides the step rate 1/dt_s")
    gusts: tuple[GustConfig, ...] = spec(  # a list or dicts are converted
        (), doc="discrete 1-cosine gusts")

    def __post_init__(self) -> None:
        if isinstance(self.n_modes, bool) or not isinstance(self.n_modes, int | np.integer):
            fail("n_modes", f"expected an integer, got {self.n_modes!r}")
        check_ranges(self)  # every number (finite, in its range) and every choice
        if self.shear == "log" and self.roughness_m >= self.ref_height_m:
            fail(
                "roughness_m",
                f"must be below ref_height_m ({self.ref_height_m!r} m) for the log profile, "
                f"got {self.roughness_m!r}",
            )
        if isinstance(self.gusts, str | bytes) or not hasattr(self.gusts, "__iter__"):
            fail("gusts", f"expected a sequence of GustConfig, got {self.gusts!r}")
        gusts = []
        for i, gust in enumerate(self.gusts):
            if isinstance(gust, dict):
                try:
                    gust = GustConfig(**gust)
                except ValueError as err:
                    raise ValueError(f"gusts[{i}].{err}") from err
                except TypeError as err:
                    raise ValueError(f"gusts[{i}]: {err}") from err
            if not isinstance(gust, GustConfig):
                fail(f"gusts[{i}]", f"expected a GustConfig, got {gust!r}")
            gusts.append(gust)
        object.__setattr__(self, "gusts", tuple(gusts))

    @property
    def blows(self) -> bool:
        """Whether there is any wind at all (a mean, turbulence or a gust)."""
        return bool(self.mean_speed_mps > 0 or (self.turbulence != "none" and self.w20_mps > 0)
                    or self.gusts)
