"""The turbulence's construction: random Fourier modes drawn from a seed.

The frozen Dryden field (:mod:`swarm.model.wind.spectra`) is a sum of random Fourier modes,
advected with the mean wind (Taylor's hypothesis)::

    u_turb(p, t) = sum_j a_j e_c(j) cos(k_j . (p - U_adv t) + phi_j),  e_c(j): e1, e2 or e3

``U_adv`` is the mean wind at ``turbulence_altitude_m`` (through the shear profile)
along ``e1``, or ``advection_speed_mps`` along ``e1`` when given. With zero mean wind and
no override nothing is advected: the turbulence is then frozen in time, and only a
moving drone feels it vary.

Construction, per component ``c`` in ``(u, v, w)`` with ``M = n_modes`` modes, all of
equal amplitude ``a = sqrt(2 sigma_c^2 / M)`` and uniform random phase ``phi_j``: the
wavevector is ``k = k1 e1 + k2 e2 + k3 e3`` with ``k1, k2, k3`` independent. Each part is
drawn (by inverse CDF, stratified into ``M`` equal-probability bins) from one of the two
normalised 1-D Dryden spectra with the component's length scale ``L_c``: the
longitudinal ``p_f`` along the axis of the component itself (``k1`` for ``u``, ``k2``
for ``v``, ``k3`` for ``w``), the lateral ``p_g`` on the two other axes; transverse parts
get a random sign. The covariance of component ``c`` at separation ``r = (r1, r2, r3)``
(along, across, vertical) is then, exactly in expectation,

    R_c(r) = sigma_c^2 rho_c1(r1) rho_c2(r2) rho_c3(r3),  rho_ci = f if i == c else g

(:func:`turbulence_covariance`). Along the wind this is the Dryden correlation (``f``
for ``u``, ``g`` for ``v`` and ``w``), so the 1-D spectra seen along the wind are exactly
the standard's; across the wind and vertically each component decorrelates with the
form isotropic turbulence would give it (longitudinal for the component parallel to the
separation, lateral otherwise). The three components are mutually uncorrelated. The
field is not divergence-free. The point variance is ``sigma_c^2`` in expectation over
seeds, and the spatial variance of one realisation is exactly ``sigma_c^2``; a single
point is a sum of ``M`` cosines, close to Gaussian for ``M = 64``.

Determinism: the draws come from ``numpy.random.default_rng(seed)`` in a fixed order
(per component u, v, w: the along-wind part, then the two transverse parts with their
signs, then the phases), so the same seed gives bit-identical modes in every process on
the same machine and numpy build (across machines, to rounding).
"""

from __future__ import annotations

import math

import numpy as np

from swarm.model.wind.kernel import M_AMPLITUDE, M_KX, M_KZ, M_PHASE, MODE_COLUMNS
from swarm.model.wind.spectra import DrydenParameters, lateral_correlation, longitudinal_correlation


def _sample_longitudinal(prob: np.ndarray, length_m: float) -> np.ndarray:
    """Inverse CDF of ``p_f``: ``F(K) = (2 / pi) arctan(L K)`` [rad/m]."""
    # tan(pi P / 2) = 1 / tan(pi (1 - P) / 2): accurate in the tail, 0 at P = 0.
    return 1.0 / np.tan(0.5 * np.pi * (1.0 - prob)) / length_m


def _sample_lateral(prob: np.ndarray, length_m: float) -> np.ndarray:
    """Inverse CDF of ``p_g`` [rad/m].

    With ``x = L K = cot(delta / 2)``, ``1 - F = (delta + sin(delta) / 2) / pi``; solve for
    ``delta`` in (0, pi] by Newton's method. The left side is increasing and concave, and
    ``delta_0 = c / 1.5`` lies left of the root, so the iteration rises monotonically; it
    is at machine precision after 5 steps, 8 are taken (a fixed count, for determinism).
    """
    c = np.pi * (1.0 - prob)
    delta = c / 1.5
    for _ in range(8):
        delta = delta - (delta + 0.5 * np.sin(delta) - c) / (1.0 + 0.5 * np.cos(delta))
    return 1.0 / np.tan(0.5 * delta) / length_m


def draw_modes(
    dryden: DrydenParameters | None, n_modes: int, seed: int, axes: np.ndarray
) -> np.ndarray:
    """Draw the Fourier modes of the field.

    Args:
        dryden: Intensities and lengths, or None when turbulence is off.
        n_modes: M, the modes per component.
        seed: Seed of ``numpy.random.default_rng``.
        axes: Rows e1 (along wind), e2 (across), e3 (up), shape (3, 3).

    Returns:
        The packed modes (layout in :mod:`swarm.model.wind.kernel`), shape (MODE_COLUMNS, 3 M),
        or (MODE_COLUMNS, 0) when turbulence is off or every sigma is zero.
    """
    if dryden is None or max(dryden.sigmas) == 0.0:
        return np.zeros((MODE_COLUMNS, 0))
    m = n_modes
    rng = np.random.default_rng(seed)
    amplitude_scale = math.sqrt(2.0 / m)
    blocks = []
    for comp, (sigma, length) in enumerate(
        zip(dryden.sigmas, dryden.spectral_lengths_m, strict=True)
    ):
        k_local = np.empty((m, 3))
        for axis in range(3):
            if axis == 0:  # along-wind part: stratified bins in order
                prob = (np.arange(m) + rng.random(m)) / m
            else:  # transverse parts: stratified bins in random order
                prob = (rng.permutation(m) + rng.random(m)) / m
            sampler = _sample_longitudinal if axis == comp else _sample_lateral
            k = sampler(prob, length)
            if axis != 0:
                k = k * np.where(rng.random(m) < 0.5, -1.0, 1.0)
            k_local[:, axis] = k
        phase = rng.uniform(0.0, 2.0 * np.pi, m)
        block = np.empty((m, MODE_COLUMNS))
        block[:, M_KX : M_KZ + 1] = k_local @ axes  # k1 e1 + k2 e2 + k3 e3
        block[:, M_PHASE] = phase
        block[:, M_AMPLITUDE] = amplitude_scale * sigma
        blocks.append(block)
    return np.concatenate(blocks).T


def turbulence_covariance(
    dryden: DrydenParameters | None, axes: np.ndarray, separation: np.ndarray
) -> np.ndarray:
    """Model covariance of the (u, v, w) components at a separation (module docstring).

    Args:
        dryden: Intensities and lengths, or None when turbulence is off.
        axes: Rows e1 (along wind), e2 (across), e3 (up), shape (3, 3).
        separation: Separation vectors in the inertial frame, shape (..., 3) [m].

    Returns:
        Covariances of (u, v, w), shape (..., 3) [(m/s)^2]; zeros if turbulence is off.
    """
    sep = np.asarray(separation, dtype=float)
    local = sep @ axes.T  # (..., 3): along, across, vertical
    out = np.zeros(sep.shape)
    if dryden is None:
        return out
    for comp, (sigma, length) in enumerate(
        zip(dryden.sigmas, dryden.spectral_lengths_m, strict=True)
    ):
        rho = np.ones(sep.shape[:-1])
        for axis in range(3):
            corr = longitudinal_correlation if axis == comp else lateral_correlation
            rho = rho * corr(local[..., axis], length)
        out[..., comp] = sigma**2 * rho
    return out
