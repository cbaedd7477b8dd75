"""Dryden turbulence as the standards state it: intensities, length scales, spectra.

Low-altitude model of MIL-F-8785C or MIL-HDBK-1797, formulas in feet (``h`` clamped to
``[10, 1000] ft``, the range of the low-altitude model; below about 10 ft the formulas
degenerate):

* ``sigma_w = 0.1 W20``, ``sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 h)^0.4``, with
  ``W20`` the wind speed at 20 ft;
* ``L_u = h / (0.177 + 0.000823 h)^1.2``; MIL-F-8785C ``L_v = L_u``, ``L_w = h``;
  MIL-HDBK-1797 ``L_v = L_u / 2``, ``L_w = h / 2``.

The components ``u, v, w`` are along the mean wind, across it and vertical. The field
is evaluated at ONE altitude, ``turbulence_altitude_m``: a frozen, homogeneous field
cannot have spectra that vary with altitude, so the whole field (at every ``z``) has the
intensities and length scales of that altitude (nor does it vanish at the ground).

One-sided spatial spectra (``K`` in rad/m, each integrating to ``sigma^2`` over
``0..inf``), written with the normalised 1-D spectra of a length scale ``L``:

* longitudinal ``p_f(K) = (2 L / pi) / (1 + (L K)^2)``, whose cosine transform is
  ``f(r) = exp(-r / L)``: ``Phi_u = sigma_u^2 p_f`` with ``L = L_u``;
* lateral ``p_g(K) = (L / pi) (1 + 3 (L K)^2) / (1 + (L K)^2)^2``, transform
  ``g(r) = (1 - r / (2 L)) exp(-r / L)``: ``Phi_v = sigma_v^2 p_g`` with ``L = L_v``,
  likewise ``w``.

MIL-HDBK-1797 states ``L_v = L_u / 2`` and ``L_w = h / 2`` but writes its spectra with
``2 L_v`` and ``2 L_w`` (``Phi_v = sigma_v^2 (2 L_v / pi) (1 + 12 (L_v K)^2) /
(1 + 4 (L_v K)^2)^2``), so its velocity field is the same as MIL-F-8785C's; the lengths
that enter the spectra above are :attr:`DrydenParameters.spectral_lengths_m`.
"""

from __future__ import annotations

import typing
from dataclasses import dataclass
from typing import Literal

import numpy as np

from swarm.model.wind._checks import check_choice, check_finite, fail

FT_M = 0.3048  # one foot [m]
DRYDEN_MIN_ALTITUDE_FT = 10.0  # below this the low-altitude formulas degenerate [ft]
DRYDEN_MAX_ALTITUDE_FT = 1000.0  # top of the low-altitude model [ft]

Turbulence = Literal["none", "dryden"]  # WindConfig.turbulence
DrydenStandard = Literal["MIL-F-8785C", "MIL-HDBK-1797"]  # WindConfig.standard
TURBULENCE_MODELS: tuple[Turbulence, ...] = typing.get_args(Turbulence)
DRYDEN_STANDARDS: tuple[DrydenStandard, ...] = typing.get_args(DrydenStandard)


@dataclass(frozen=True)
class DrydenParameters:
    """Dryden low-altitude intensities and length scales, as the standard states them."""

    sigma_u: float  # along-wind intensity [m/s]
    sigma_v: float  # cross-wind intensity [m/s]
    sigma_w: float  # vertical intensity [m/s]
    L_u: float  # along-wind length scale [m]
    L_v: float  # cross-wind length scale [m]
    L_w: float  # vertical length scale [m]
    standard: str = "MIL-F-8785C"  # which standard the lengths follow
    altitude_m: float | None = None  # altitude the formulas used, after clamping [m]

    @property
    def sigmas(self) -> tuple[float, float, float]:
        """(sigma_u, sigma_v, sigma_w) [m/s]."""
        return (self.sigma_u, self.sigma_v, self.sigma_w)

    @property
    def spectral_lengths_m(self) -> tuple[float, float, float]:
        """The lengths L that enter the MIL-F-8785C-form spectra of the notes [m].

        Phi_u(K) = sigma_u^2 (2 L / pi) / (1 + (L K)^2) with L = L_u, and
        Phi_v(K) = sigma_v^2 (L / pi) (1 + 3 (L K)^2) / (1 + (L K)^2)^2 with L = L_v, likewise
        w. MIL-HDBK-1797 writes the v and w spectra with 2 L_v and 2 L_w, so there the
        lengths are (L_u, 2 L_v, 2 L_w), the same numbers as MIL-F-8785C's.
        """
        if self.standard == "MIL-HDBK-1797":
            return (self.L_u, 2.0 * self.L_v, 2.0 * self.L_w)
        return (self.L_u, self.L_v, self.L_w)


def dryden_parameters(altitude_m: float, w20_mps: float, standard: str) -> DrydenParameters:
    """Low-altitude Dryden intensities and length scales (formulas in the module docstring).

    Args:
        altitude_m: Altitude above ground [m], > 0.
        w20_mps: Wind speed at 20 ft [m/s], >= 0.
        standard: One of :data:`DRYDEN_STANDARDS`, "MIL-F-8785C" or "MIL-HDBK-1797".

    Returns:
        The intensities [m/s] and length scales [m], in SI units.

    Raises:
        ValueError: On an unknown standard or an out-of-range number.
    """
    check_choice("standard", standard, DRYDEN_STANDARDS)
    if check_finite("altitude_m", altitude_m) <= 0:
        fail("altitude_m", f"must be > 0 [m], got {altitude_m!r}")
    if check_finite("w20_mps", w20_mps) < 0:
        fail("w20_mps", f"must be >= 0 [m/s], got {w20_mps!r}")
    h_ft = min(max(float(altitude_m) / FT_M, DRYDEN_MIN_ALTITUDE_FT), DRYDEN_MAX_ALTITUDE_FT)
    base = 0.177 + 0.000823 * h_ft
    sigma_w = 0.1 * float(w20_mps)
    sigma_uv = sigma_w / base**0.4
    l_u = h_ft / base**1.2 * FT_M
    h_m = h_ft * FT_M
    if standard == "MIL-HDBK-1797":
        l_v, l_w = l_u / 2.0, h_m / 2.0
    else:
        l_v, l_w = l_u, h_m
    return DrydenParameters(
        sigma_u=sigma_uv,
        sigma_v=sigma_uv,
        sigma_w=sigma_w,
        L_u=l_u,
        L_v=l_v,
        L_w=l_w,
        standard=standard,
        altitude_m=h_m,
    )


def longitudinal_correlation(r: np.ndarray | float, length_m: float) -> np.ndarray:
    """Dryden longitudinal correlation ``f(r) = exp(-|r| / L)``, shape of ``r``."""
    return np.exp(-np.abs(np.asarray(r, dtype=float)) / length_m)


def lateral_correlation(r: np.ndarray | float, length_m: float) -> np.ndarray:
    """Dryden lateral correlation ``g(r) = (1 - |r| / (2 L)) exp(-|r| / L)``, shape of ``r``."""
    a = np.abs(np.asarray(r, dtype=float)) / length_m
    return (1.0 - 0.5 * a) * np.exp(-a)


def dryden_spectra(params: DrydenParameters, omega: np.ndarray) -> np.ndarray:
    """One-sided spatial spectra ``Phi_u, Phi_v, Phi_w`` [(m/s)^2 / (rad/m)].

    Args:
        params: Intensities and lengths.
        omega: Spatial frequencies, shape (K,) [rad/m].

    Returns:
        Shape (3, K); each row integrates to sigma^2 over 0..inf.
    """
    omega = np.asarray(omega, dtype=float)
    (l_u, l_v, l_w), (s_u, s_v, s_w) = params.spectral_lengths_m, params.sigmas
    phi_u = s_u**2 * (2.0 * l_u / np.pi) / (1.0 + (l_u * omega) ** 2)

    def lateral(sigma: float, length: float) -> np.ndarray:
        x2 = (length * omega) ** 2
        return sigma**2 * (length / np.pi) * (1.0 + 3.0 * x2) / (1.0 + x2) ** 2

    return np.stack([phi_u, lateral(s_v, l_v), lateral(s_w, l_w)])
