"""Tests of the shared wind field: closed forms, statistics over seeds, JIT agreement.

Statistical tests use fixed seeds, so each either always passes or always fails; the
tolerances are set from the sampling error of the estimate they check (stated at each).
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import integrate, signal

from swarm.model.wind import (
    DEFAULT_GUST_FRONT_SPEED_MPS,
    GUST_COLUMNS,
    MODE_COLUMNS,
    N_PARAMS,
    GustConfig,
    WindConfig,
    WindField,
    dryden_parameters,
    dryden_spectra,
    fast_cos,
    lateral_correlation,
    longitudinal_correlation,
    paper_signal,
    paper_signal_kernel,
    wind_kernel,
)
from swarm.model.wind.gusts import gusts_for
from swarm.model.wind.kernel import SOURCE_ALL, velocity_batch

REPO = Path(__file__).resolve().parents[1]

# Light turbulence at 5 m (the notes' example), wind toward 30 deg so that the
# along/across/vertical rotation is exercised.
TURB = WindConfig(
    mean_speed_mps=5.0,
    direction_deg=30.0,
    turbulence="dryden",
    w20_mps=7.7,
    turbulence_altitude_m=5.0,
)
N_SEEDS = 200
# 10 x 10 grid of base points 500 m apart: >= 13 L_u, so points of one seed are
# uncorrelated (exp(-13.7) ~ 1e-6).
_GX, _GY = np.meshgrid(np.arange(10) * 500.0, np.arange(10) * 500.0)
BASE = np.column_stack([_GX.ravel(), _GY.ravel(), np.full(100, 5.0)])


def _lateral_cdf(x: np.ndarray) -> np.ndarray:
    """CDF of the normalised lateral Dryden spectrum in x = L K."""
    return (2.0 * np.arctan(x) - x / (1.0 + x**2)) / np.pi


def _longitudinal_cdf(x: np.ndarray) -> np.ndarray:
    return 2.0 * np.arctan(x) / np.pi


def _local(field: WindField, v: np.ndarray) -> np.ndarray:
    """Inertial (..., 3) -> (u along, v across, w vertical)."""
    return v @ field.axes.T


class Ensemble:
    """N_SEEDS fields of TURB and their (u, v, w) turbulence at BASE, evaluated once."""

    def __init__(self) -> None:
        self.fields = [WindField(TURB, seed) for seed in range(N_SEEDS)]
        self.base = [_local(f, f.turbulence(0.0, BASE)) for f in self.fields]
        self.sigma2 = np.square(self.fields[0].dryden.sigmas)

    def rho(self, separation: np.ndarray) -> np.ndarray:
        """E[a(x) a(x + r)] / sigma^2 per component (u, v, w), over seeds and base points."""
        products = [
            a * _local(f, f.turbulence(0.0, BASE + separation))
            for f, a in zip(self.fields, self.base, strict=True)
        ]
        return np.concatenate(products).mean(axis=0) / self.sigma2


@pytest.fixture(scope="module")
def ensemble() -> Ensemble:
    return Ensemble()


# --- Dryden parameters --------------------------------------------------------------------


def test_dryden_parameters_reproduce_the_notes_example() -> None:
    p = dryden_parameters(5.0, 7.7, "MIL-F-8785C")
    # h = 16.4 ft: L_u = 16.4 / 0.1905^1.2 ft = 120 ft = 36.6 m; sigma_u = 0.77 / 0.1905^0.4.
    assert p.L_u == pytest.approx(36.57, abs=0.05)
    assert p.L_v == p.L_u
    assert p.L_w == pytest.approx(5.0)
    assert p.sigma_w == pytest.approx(0.77)
    assert p.sigma_u == pytest.approx(1.495, abs=0.005)
    assert p.sigma_v == p.sigma_u


def test_dryden_1797_halves_the_lengths_but_not_the_spectra() -> None:
    c = dryden_parameters(5.0, 7.7, "MIL-F-8785C")
    h = dryden_parameters(5.0, 7.7, "MIL-HDBK-1797")
    assert h.L_w == pytest.approx(5.0 / 2)
    assert h.L_v == pytest.approx(h.L_u / 2)
    assert h.L_u == pytest.approx(c.L_u)
    assert h.sigmas == pytest.approx(c.sigmas)
    # 1797 writes Phi_v, Phi_w with 2 L_v, 2 L_w: same spectra as 8785C.
    assert h.spectral_lengths_m == pytest.approx(c.spectral_lengths_m)


def test_dryden_altitude_is_clamped_to_the_low_altitude_range() -> None:
    low = dryden_parameters(10 * 0.3048, 7.7, "MIL-F-8785C")
    assert dryden_parameters(0.5, 7.7, "MIL-F-8785C") == low
    assert low.L_w == pytest.approx(3.048)
    high = dryden_parameters(1000 * 0.3048, 7.7, "MIL-F-8785C")
    assert dryden_parameters(2000.0, 7.7, "MIL-F-8785C") == high


def test_dryden_spectra_integrate_to_the_variances() -> None:
    p = dryden_parameters(5.0, 7.7, "MIL-F-8785C")
    for row, sigma in enumerate(p.sigmas):
        total, _ = integrate.quad(
            lambda k, r=row: dryden_spectra(p, np.array([k]))[r, 0], 0, np.inf
        )
        assert total == pytest.approx(sigma**2, rel=1e-6)


# --- turbulence construction and statistics ------------------------------------------------


def test_wavenumbers_are_stratified_draws_of_the_dryden_spectra() -> None:
    """Each part of each wavevector: one draw per equal-probability bin of its 1-D spectrum.

    Longitudinal spectrum on the component's own axis, lateral on the two others; the
    check is exact (sorted CDF values fall one per bin), not statistical.
    """
    field = WindField(TURB, 7)
    m = TURB.n_modes
    modes = field.packed[1].T
    assert modes.shape == (3 * m, MODE_COLUMNS)
    lengths = field.dryden.spectral_lengths_m
    for comp in range(3):
        block = modes[comp * m : (comp + 1) * m]
        k_local = block[:, 0:3] @ field.axes.T
        for axis in range(3):
            x = np.abs(k_local[:, axis]) * lengths[comp]
            cdf = _longitudinal_cdf(x) if axis == comp else _lateral_cdf(x)
            strata = np.floor(np.sort(cdf) * m + 1e-9)
            np.testing.assert_array_equal(strata, np.arange(m))
        assert np.all(k_local[:, 0] > 0)
        # equal amplitudes sqrt(2 sigma^2 / M)
        expected = math.sqrt(2.0 / m) * field.dryden.sigmas[comp]
        np.testing.assert_allclose(block[:, 4], expected, rtol=1e-15)


def test_point_variance_matches_sigma_squared(ensemble: Ensemble) -> None:
    # 200 seeds x 100 uncorrelated points: the variance estimate has relative standard
    # error ~ sqrt(2 / 20000) = 1 %, so 10 % is a > 5-sigma band.
    samples = np.concatenate(ensemble.base)
    sig = np.sqrt(ensemble.sigma2)
    np.testing.assert_allclose(samples.var(axis=0) / sig**2, 1.0, atol=0.10)
    np.testing.assert_allclose(samples.mean(axis=0) / sig, 0.0, atol=0.05)
    # the components are uncorrelated: cross-correlation SE ~ 1/sqrt(20000) = 0.007
    corr = np.corrcoef(samples.T)
    assert np.all(np.abs(corr[np.triu_indices(3, 1)]) < 0.05)


@pytest.mark.parametrize("fraction", [0.5, 1.0])
def test_along_wind_correlation_is_dryden(ensemble: Ensemble, fraction: float) -> None:
    """E[u(x) u(x + r e1)] = sigma_u^2 exp(-r/L_u); v, w: (1 - r/2L) exp(-r/L).

    The mean of 20000 products of unit-variance pairs with correlation rho has standard
    error sqrt((1 + rho^2) / 20000) < 0.01, so 0.05 is a 5-sigma band; it still tells
    the two forms apart (at r = L: 0.37 vs 0.18, at r = L/2: 0.61 vs 0.45).
    """
    field = ensemble.fields[0]
    e1 = field.axes[0]
    lengths = field.dryden.spectral_lengths_m
    for length in sorted(set(lengths)):  # L_u = L_v: one evaluation serves both
        r = fraction * length
        rho = ensemble.rho(r * e1)
        for comp in (c for c in range(3) if lengths[c] == length):
            corr = longitudinal_correlation if comp == 0 else lateral_correlation
            assert rho[comp] == pytest.approx(float(corr(r, length)), abs=0.05), (comp, r)


@pytest.mark.parametrize("axis", [1, 2], ids=["across", "vertical"])
def test_correlation_decays_across_the_wind_and_vertically(ensemble: Ensemble, axis: int) -> None:
    """Cross-wind and vertical separations decorrelate, as turbulence_covariance states.

    Same 0.05 band as the along-wind test (standard error < 0.01).
    """
    field = ensemble.fields[0]
    direction = field.axes[axis]
    lengths = field.dryden.spectral_lengths_m
    for length in sorted(set(lengths)):
        comps = [c for c in range(3) if lengths[c] == length]
        rhos = []
        for fraction in (0.1, 0.5, 1.0, 10.0):
            sep = fraction * length * direction
            rho = ensemble.rho(sep)[comps]
            model = field.turbulence_covariance(sep)[comps] / ensemble.sigma2[comps]
            np.testing.assert_allclose(rho, model, atol=0.05, err_msg=f"{comps} at {fraction} L")
            rhos.append(rho)
        rhos = np.array(rhos)  # (fraction, component)
        assert np.all(rhos[0] > rhos[1]) and np.all(rhos[1] > rhos[2]), rhos
        assert np.all(np.abs(rhos[3]) < 0.05) and np.all(rhos[0] > 0.8), rhos


def test_turbulence_covariance_is_separable_closed_form() -> None:
    field = WindField(TURB, 0)
    l_u, l_v, l_w = field.dryden.spectral_lengths_m
    s_u, s_v, s_w = field.dryden.sigmas
    r = np.array([3.0, 4.0, 1.5])  # along, across, vertical [m]
    sep = r @ field.axes
    cov = field.turbulence_covariance(sep)
    f, g = longitudinal_correlation, lateral_correlation
    assert cov[0] == pytest.approx(s_u**2 * f(3.0, l_u) * g(4.0, l_u) * g(1.5, l_u))
    assert cov[1] == pytest.approx(s_v**2 * g(3.0, l_v) * f(4.0, l_v) * g(1.5, l_v))
    assert cov[2] == pytest.approx(s_w**2 * g(3.0, l_w) * g(4.0, l_w) * f(1.5, l_w))
    np.testing.assert_allclose(field.turbulence_covariance(np.zeros(3)), [s_u**2, s_v**2, s_w**2])


def test_along_wind_spectrum_band_powers() -> None:
    """Periodogram of a long along-wind line, summed in bands, vs the integral of Phi.

    20 seeds x 4096 points, dx = L/16 (aliasing above K = 50/L: < 1.3 % of the variance),
    resolution 0.025/L, Hann window. With stratified draws the number of modes in a
    band varies by at most ~1 per seed; the thinnest band holds ~3.8 modes per seed, so
    its 20-seed mean is within ~5 %; 15 % leaves room for leakage at the band edges.
    """
    n, seeds = 4096, 20
    bands = [(0.1, 0.5), (0.5, 2.0), (2.0, 8.0), (8.0, 24.0)]  # in units of 1/L
    field0 = WindField(TURB, 0)
    e1 = field0.axes[0]
    params = field0.dryden
    cdfs = (_longitudinal_cdf, _lateral_cdf, _lateral_cdf)
    for comp, length in enumerate(params.spectral_lengths_m):
        dx = length / 16.0
        line = np.arange(n)[:, None] * dx * e1 + np.array([0.0, 0.0, 5.0])
        power = np.zeros(len(bands))
        for seed in range(seeds):
            field = WindField(TURB, 1000 + seed)
            x = _local(field, field.turbulence(0.0, line))[:, comp]
            freq, psd = signal.periodogram(x, fs=1.0 / dx, window="hann", scaling="density")
            k_l = 2.0 * np.pi * freq * length
            df = freq[1] - freq[0]
            for b, (lo, hi) in enumerate(bands):
                power[b] += psd[(k_l >= lo) & (k_l < hi)].sum() * df / seeds
        sigma2 = params.sigmas[comp] ** 2
        expected = [sigma2 * (cdfs[comp](hi) - cdfs[comp](lo)) for lo, hi in bands]
        np.testing.assert_allclose(power, expected, rtol=0.15, err_msg=f"component {comp}")


def test_taylor_frozen_turbulence_is_advected_by_the_mean_wind() -> None:
    cfg = WindConfig(
        mean_speed_mps=5.0,
        direction_deg=30.0,
        shear="log",
        turbulence="dryden",
        w20_mps=7.7,
        turbulence_altitude_m=5.0,
    )
    field = WindField(cfg, 3)
    u_adv = field.advection_velocity
    # advected with the log-profile mean at the turbulence altitude
    speed = 5.0 * math.log(5.0 / 0.046) / math.log(6.096 / 0.046)
    np.testing.assert_allclose(u_adv, speed * field.axes[0], atol=1e-12)
    pts = np.random.default_rng(0).uniform(-50, 50, size=(20, 3))
    for t in (0.37, 12.5, 1000.0):
        np.testing.assert_allclose(
            field.turbulence(t, pts), field.turbulence(0.0, pts - u_adv * t), rtol=0, atol=1e-12
        )
    assert not np.allclose(field.turbulence(1.0, pts), field.turbulence(0.0, pts))


def test_zero_mean_wind_freezes_turbulence_unless_advection_is_given() -> None:
    still = WindField(WindConfig(turbulence="dryden", w20_mps=7.7), 1)
    pts = np.random.default_rng(1).uniform(-20, 20, size=(10, 3))
    np.testing.assert_array_equal(still.advection_velocity, 0.0)
    np.testing.assert_array_equal(still.turbulence(42.0, pts), still.turbulence(0.0, pts))
    moving = WindField(
        WindConfig(turbulence="dryden", w20_mps=7.7, direction_deg=90, advection_speed_mps=3.0), 1
    )
    np.testing.assert_allclose(moving.advection_velocity, [0.0, 3.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(
        moving.turbulence(2.0, pts), moving.turbulence(0.0, pts - [0.0, 6.0, 0.0]), atol=1e-12
    )


def test_no_turbulence_gives_no_modes() -> None:
    for cfg in (WindConfig(w20_mps=7.7), WindConfig(turbulence="dryden", w20_mps=0.0)):
        field = WindField(cfg, 0)
        assert field.packed[1].shape == (MODE_COLUMNS, 0)
        np.testing.assert_array_equal(field.turbulence(1.0, BASE[:5]), 0.0)


# --- determinism ------------------------------------------------------------------------------


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**32), other=st.integers(0, 2**32))
def test_same_seed_same_field_other_seed_different(seed: int, other: int) -> None:
    a, b = WindField(TURB, seed), WindField(TURB, seed)
    for x, y in zip(a.packed, b.packed, strict=True):
        np.testing.assert_array_equal(x, y)
    pts = BASE[:7]
    np.testing.assert_array_equal(a.velocity(3.5, pts), b.velocity(3.5, pts))
    if other != seed:
        c = WindField(TURB, other)
        assert not np.array_equal(a.packed[1], c.packed[1])
        assert not np.allclose(a.velocity(3.5, pts), c.velocity(3.5, pts))


def _digest(field: WindField) -> str:
    h = hashlib.sha256()
    for array in field.packed:
        h.update(array.tobytes())
    return h.hexdigest()


@pytest.mark.slow  # a Python subprocess
def test_another_process_builds_the_bit_identical_field() -> None:
    code = (
        "from swarm.model.wind import GustConfig, WindConfig, WindField\n"
        "import hashlib\n"
        "cfg = WindConfig(mean_speed_mps=5.0, direction_deg=30.0, turbulence='dryden',"
        " w20_mps=7.7, gusts=(GustConfig(start_s=1.0),))\n"
        "h = hashlib.sha256()\n"
        "for a in WindField(cfg, 99).packed: h.update(a.tobytes())\n"
        "print(h.hexdigest())\n"
    )
    env = {**os.environ, "PYTHONPATH": str(REPO), "PYTHONHASHSEED": "12345"}
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True
    )
    cfg = WindConfig(
        mean_speed_mps=5.0,
        direction_deg=30.0,
        turbulence="dryden",
        w20_mps=7.7,
        gusts=(GustConfig(start_s=1.0),),
    )
    assert out.stdout.strip() == _digest(WindField(cfg, 99))


# --- mean wind and shear ------------------------------------------------------------------


@pytest.mark.parametrize("h", [0.5, 2.0, 6.096, 20.0])
def test_power_law_and_log_profiles(h: float) -> None:
    psi = math.radians(120.0)
    e1 = np.array([math.cos(psi), math.sin(psi), 0.0])
    common = {"mean_speed_mps": 4.0, "direction_deg": 120.0, "ref_height_m": 6.096}
    power = WindField(WindConfig(shear="power", shear_exponent=0.2, **common), 0)
    log = WindField(WindConfig(shear="log", roughness_m=0.03, **common), 0)
    none = WindField(WindConfig(**common), 0)
    p = np.array([1.0, -2.0, h])
    np.testing.assert_allclose(power.mean(p), 4.0 * (h / 6.096) ** 0.2 * e1, atol=1e-12)
    np.testing.assert_allclose(
        log.mean(p), 4.0 * math.log(h / 0.03) / math.log(6.096 / 0.03) * e1, atol=1e-12
    )
    np.testing.assert_allclose(none.mean(p), 4.0 * e1, atol=1e-12)
    np.testing.assert_allclose(power.velocity(0.0, p), power.mean(p), atol=0)


def test_shear_is_finite_on_and_below_the_ground() -> None:
    pts = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 0.0, 0.01]])
    power = WindField(WindConfig(mean_speed_mps=4.0, shear="power"), 0).mean(pts)
    log = WindField(WindConfig(mean_speed_mps=4.0, shear="log"), 0).mean(pts)
    assert np.all(np.isfinite(power)) and np.all(np.isfinite(log))
    # power law clamped at 0.1 m; log profile zero at and below z0
    np.testing.assert_allclose(power[:, 0], 4.0 * (0.1 / 6.096) ** (1 / 7))
    np.testing.assert_array_equal(log, 0.0)


# --- gusts ------------------------------------------------------------------------------------


def _gust_field(**gust: object) -> WindField:
    g = GustConfig(
        **{
            "start_s": 2.0,
            "origin_m": (1.0, 2.0, 3.0),
            "heading_deg": 30.0,
            "amplitude_mps": 3.0,
            "direction": (0.0, 0.0, 2.0),
            "half_length_m": 10.0,
            **gust,
        }
    )
    return WindField(WindConfig(mean_speed_mps=4.0, gusts=(g,)), 0)


def test_gust_shape_peak_and_support() -> None:
    field = _gust_field()
    c, p0 = 4.0, np.array([1.0, 2.0, 3.0])
    assert field.gust_speeds == (c,)
    # peak V_m along the normalised direction when s = d_m
    np.testing.assert_allclose(field.gusts(2.0 + 10.0 / c, p0), [0.0, 0.0, 3.0], atol=1e-12)
    np.testing.assert_array_equal(field.gusts(2.0 - 1e-9, p0), 0.0)
    np.testing.assert_array_equal(field.gusts(2.0 + 20.0 / c + 1e-9, p0), 0.0)
    t = np.linspace(2.0, 2.0 + 20.0 / c, 41)
    wz = np.array([field.gusts(ti, p0)[2] for ti in t])
    np.testing.assert_allclose(wz, 1.5 * (1 - np.cos(np.pi * c * (t - 2.0) / 10.0)), atol=1e-12)


def test_gust_reaches_downwind_drones_later() -> None:
    field = _gust_field()
    c = 4.0
    n = np.array([math.cos(math.radians(30)), math.sin(math.radians(30)), 0.0])
    across = np.array([-n[1], n[0], 0.0])
    p0 = np.array([1.0, 2.0, 3.0])
    for t in np.linspace(1.0, 10.0, 37):
        here = field.gusts(t, p0)
        np.testing.assert_allclose(field.gusts(t + 10.0 / c, p0 + 10.0 * n), here, atol=1e-12)
        # a planar front: offsets across its path and in altitude see it at the same time
        np.testing.assert_allclose(
            field.gusts(t, p0 + 7.0 * across + [0, 0, 5.0]), here, atol=1e-12
        )


def test_gust_front_speed_defaults() -> None:
    g = GustConfig(start_s=0.0)
    assert WindField(WindConfig(mean_speed_mps=3.0, gusts=(g,)), 0).gust_speeds == (3.0,)
    assert WindField(WindConfig(gusts=(g,)), 0).gust_speeds == (DEFAULT_GUST_FRONT_SPEED_MPS,)
    fast = GustConfig(start_s=0.0, speed_mps=7.0)
    assert WindField(WindConfig(mean_speed_mps=3.0, gusts=(fast,)), 0).gust_speeds == (7.0,)


def test_gusts_sum() -> None:
    a = GustConfig(start_s=0.0, amplitude_mps=2.0, half_length_m=5.0)
    b = GustConfig(start_s=0.5, amplitude_mps=1.0, direction=(0.0, 1.0, 0.0))
    both = WindField(WindConfig(gusts=(a, b)), 0)
    pts = np.random.default_rng(2).uniform(-5, 5, size=(30, 3))
    for t in (0.3, 1.0, 2.2):
        expected = WindField(WindConfig(gusts=(a,)), 0).gusts(t, pts) + WindField(
            WindConfig(gusts=(b,)), 0
        ).gusts(t, pts)
        np.testing.assert_allclose(both.gusts(t, pts), expected, atol=1e-15)
    assert both.packed[2].shape == (2, GUST_COLUMNS)


def test_a_gust_that_names_drones_is_no_gust_for_the_others() -> None:
    """``drones``: the named drones meet the gust as everyone does without it; any other
    meets the field without that gust, to the bit, anywhere, at any time."""
    a = GustConfig(start_s=0.0, amplitude_mps=4.0, half_length_m=5.0, drones=(2, 7))
    b = GustConfig(start_s=0.5, amplitude_mps=1.0, direction=(0.0, 1.0, 0.0))
    cfg = dict(mean_speed_mps=3.0, turbulence="dryden", w20_mps=4.0, n_modes=8)
    both = WindField(WindConfig(gusts=(a, b), **cfg), 5)
    every = WindField(WindConfig(gusts=(dataclasses.replace(a, drones=()), b), **cfg), 5)
    without = WindField(WindConfig(gusts=(b,), **cfg), 5)
    params, modes, gusts = both.packed
    pts = np.random.default_rng(3).uniform(-20, 20, size=(40, 3))
    hit = False
    for t in np.linspace(0.0, 8.0, 33):
        for drone_id, like in ((2, every), (7, every), (0, without), (3, without)):
            got, want = np.empty((len(pts), 3)), np.empty((len(pts), 3))
            velocity_batch(t, pts, params, modes, gusts_for(gusts, both.config.gusts, drone_id),
                           SOURCE_ALL, got)
            velocity_batch(t, pts, *like.packed, SOURCE_ALL, want)
            assert np.array_equal(got, want), (t, drone_id)
        hit |= not np.array_equal(every.velocity(t, pts), without.velocity(t, pts))
    assert hit  # (the gust blew somewhere)


# --- kernel agreement, shapes, the paper signal --------------------------------------------

FULL = WindConfig(
    mean_speed_mps=5.0,
    direction_deg=-40.0,
    shear="power",
    turbulence="dryden",
    w20_mps=7.7,
    n_modes=16,
    gusts=(GustConfig(start_s=1.0, half_length_m=4.0), GustConfig(start_s=3.0, heading_deg=90)),
)


@settings(max_examples=25, deadline=None)
@given(
    t=st.floats(0.0, 20.0),
    pts=st.lists(st.tuples(*[st.floats(-100.0, 100.0)] * 3), min_size=1, max_size=8),
)
def test_velocity_is_the_kernel_and_the_sum_of_sources(
    t: float, pts: list[tuple[float, float, float]]
) -> None:
    field = WindField(FULL, 5)
    p = np.array(pts)
    v = field.velocity(t, p)
    params, modes, gusts = field.packed
    for row, point in zip(v, p, strict=True):
        k = wind_kernel(t, point[0], point[1], point[2], params, modes, gusts,
                        np.empty(modes.shape[1] // 3))
        np.testing.assert_allclose(row, k, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(field.velocity(t, point), row)  # batch == one by one
    total = field.mean(p) + field.turbulence(t, p) + field.gusts(t, p)
    np.testing.assert_allclose(v, total, rtol=0, atol=1e-12)


def test_packed_layout_and_shapes() -> None:
    field = WindField(FULL, 0)
    params, modes, gusts = field.packed
    assert field.packed[1] is modes  # built once
    assert params.shape == (N_PARAMS,) and modes.shape == (MODE_COLUMNS, 3 * 16)
    assert gusts.shape == (2, GUST_COLUMNS)
    for a in field.packed:
        assert a.dtype == np.float64 and a.flags.c_contiguous and not a.flags.writeable
    assert field.velocity(0.0, np.zeros(3)).shape == (3,)
    assert field.velocity(0.0, np.zeros((5, 3))).shape == (5, 3)
    assert field.velocity(0.0, np.zeros((2, 4, 3))).shape == (2, 4, 3)
    assert field.velocity(0.0, [1.0, 2.0, 3.0]).dtype == np.float64


def test_fast_cos_matches_libm() -> None:
    rng = np.random.default_rng(4)
    xs = np.concatenate(
        [
            rng.uniform(-4.0, 4.0, 3000),
            rng.uniform(-1e6, 1e6, 3000),
            np.arange(-40, 41) * (np.pi / 4),  # octant boundaries
            [0.0, -0.0, 1e-300, 1.5e6],
        ]
    )
    mine = np.array([fast_cos(x) for x in xs])
    np.testing.assert_allclose(mine, np.cos(xs), rtol=0, atol=3e-16)
    assert math.isnan(fast_cos(float("nan")))


def test_paper_signal_matches_its_formula_and_kernel() -> None:
    assert paper_signal(0.0) == pytest.approx(2.0)  # sgn(0) = 0, cos(0) + cos(0)
    t = 1.0
    expected = 0.2 + math.cos(0.6) + math.cos(0.7) + 0.5
    assert isinstance(paper_signal(t), float)
    assert paper_signal(t) == pytest.approx(expected)
    assert paper_signal(4.0) == pytest.approx(0.2 + math.cos(2.4) + math.cos(2.8) - 0.5)
    ts = np.linspace(-30.0, 60.0, 2001)
    d = paper_signal(ts)
    assert d.shape == ts.shape
    np.testing.assert_allclose(d, [paper_signal_kernel(x) for x in ts], rtol=0, atol=1e-12)
    assert np.max(np.abs(d)) <= 2.7 + 1e-12


# --- validation ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"shear": "cubic"}, r"^shear: expected one of 'none', 'power', 'log', got 'cubic'"),
        ({"turbulence": "karman"}, r"^turbulence: "),
        ({"standard": "MIL-X"}, r"^standard: "),
        ({"mean_speed_mps": -1.0}, r"^mean_speed_mps: "),
        ({"mean_speed_mps": float("nan")}, r"^mean_speed_mps: "),
        ({"direction_deg": "north"}, r"^direction_deg: "),
        ({"ref_height_m": 0.0}, r"^ref_height_m: "),
        ({"shear_exponent": -0.1}, r"^shear_exponent: "),
        ({"roughness_m": 0.0}, r"^roughness_m: "),
        ({"shear": "log", "roughness_m": 10.0}, r"^roughness_m: "),
        ({"w20_mps": -1.0}, r"^w20_mps: "),
        ({"turbulence_altitude_m": 0.0}, r"^turbulence_altitude_m: "),
        ({"n_modes": 0}, r"^n_modes: "),
        ({"n_modes": 2.5}, r"^n_modes: "),
        ({"advection_speed_mps": -1.0}, r"^advection_speed_mps: "),
        ({"gusts": ("x",)}, r"^gusts\[0\]: "),
        ({"gusts": ({"start_s": 0.0, "half_length_m": -1.0},)}, r"^gusts\[0\]\.half_length_m: "),
    ],
)
def test_wind_config_rejects_bad_values(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        WindConfig(**kwargs)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"half_length_m": 0.0}, r"^half_length_m: "),
        ({"amplitude_mps": -1.0}, r"^amplitude_mps: "),
        ({"speed_mps": -2.0}, r"^speed_mps: "),
        ({"speed_mps": 0.0}, r"^speed_mps: "),
        ({"direction": (0.0, 0.0, 0.0)}, r"^direction: "),
        ({"origin_m": (1.0, 2.0)}, r"^origin_m: "),
        ({"start_s": float("inf")}, r"^start_s: "),
    ],
)
def test_gust_config_rejects_bad_values(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        GustConfig(**{"start_s": 0.0, **kwargs})


def test_configs_accept_lists_and_dicts_from_a_loader() -> None:
    g = GustConfig(start_s=0.0, origin_m=[1, 2, 3], direction=[0, 1, 0])
    assert g.origin_m == (1.0, 2.0, 3.0) and g.direction == (0.0, 1.0, 0.0)
    cfg = WindConfig(gusts=[{"start_s": 1.0}])
    assert cfg.gusts == (GustConfig(start_s=1.0),)
    hash(cfg)


def test_other_bad_inputs() -> None:
    with pytest.raises(ValueError, match=r"^standard: "):
        dryden_parameters(5.0, 7.7, "MIL-STD-1797")
    with pytest.raises(ValueError, match=r"^altitude_m: "):
        dryden_parameters(0.0, 7.7, "MIL-F-8785C")
    with pytest.raises(ValueError, match=r"^w20_mps: "):
        dryden_parameters(5.0, -7.7, "MIL-F-8785C")
    with pytest.raises(ValueError, match=r"^seed: "):
        WindField(TURB, -1)
    with pytest.raises(ValueError, match=r"^positions: "):
        WindField(TURB, 0).velocity(0.0, np.zeros(4))
