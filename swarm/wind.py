"""The shared wind field: mean wind with shear, Dryden turbulence, 1-cosine gusts.

One field for the whole swarm. It is a pure function of ``(t, position)`` given a
:class:`WindConfig` and an integer seed, so every drone process that builds
``WindField(config, seed)`` evaluates the same air velocity with no messages exchanged.

Frames and conventions (stated once, here):

* Inertial frame: ``x``, ``y`` horizontal, ``z`` up; altitude ``h = z`` [m].
* The field is the AIR velocity in that frame [m/s].
* Angles are measured in the horizontal plane from ``+x`` toward ``+y`` [deg]. The mean
  wind blows TOWARD ``direction_deg``: its unit vector is ``e1 = (cos psi, sin psi, 0)``;
  the cross-wind axis is ``e2 = (-sin psi, cos psi, 0)``; ``e3 = z``. The turbulence
  components ``u, v, w`` are along ``e1, e2, e3``.

Sources, summed by :func:`wind_kernel`:

1. Mean wind ``U(h) e1`` with shear, ``h`` clamped so a drone on the ground is finite:
   ``none``: ``U(h) = u_ref``; ``power``: ``U(h) = u_ref (max(h, 0.1 m) / h_ref)^alpha``;
   ``log`` (MIL-F-8785C): ``U(h) = u_ref ln(max(h, z0) / z0) / ln(h_ref / z0)``, which is
   zero at and below the roughness height ``z0``.
2. Dryden turbulence, low-altitude model of MIL-F-8785C or MIL-HDBK-1797 evaluated at ONE
   altitude, ``turbulence_altitude_m``: a frozen, homogeneous field cannot have spectra
   that vary with altitude, so the whole field (at every ``z``) has the intensities and
   length scales of that altitude (nor does it vanish at the ground). The frozen field
   is a sum of random Fourier modes, advected with the mean wind (Taylor's hypothesis)::

       u_turb(p, t) = sum_j a_j e_c(j) cos(k_j . (p - U_adv t) + phi_j),  e_c(j): e1, e2 or e3

   ``U_adv`` is the mean wind at ``turbulence_altitude_m`` (through the shear profile)
   along ``e1``, or ``advection_speed_mps`` along ``e1`` when given. With zero mean wind
   and no override nothing is advected: the turbulence is then frozen in time, and only
   a moving drone feels it vary.

   Construction, per component ``c`` in ``(u, v, w)`` with ``M = n_modes`` modes, all of
   equal amplitude ``a = sqrt(2 sigma_c^2 / M)`` and uniform random phase ``phi_j``: the
   wavevector is ``k = k1 e1 + k2 e2 + k3 e3`` with ``k1, k2, k3`` independent. Each part
   is drawn (by inverse CDF, stratified into ``M`` equal-probability bins) from one of
   the two normalised 1-D Dryden spectra with the component's length scale ``L_c``:

   * longitudinal ``p_f(K) = (2 L / pi) / (1 + (L K)^2)``, whose cosine transform is
     ``f(r) = exp(-r / L)``;
   * lateral ``p_g(K) = (L / pi) (1 + 3 (L K)^2) / (1 + (L K)^2)^2``, transform
     ``g(r) = (1 - r / (2 L)) exp(-r / L)``.

   The longitudinal one is used along the axis of the component itself (``k1`` for
   ``u``, ``k2`` for ``v``, ``k3`` for ``w``), the lateral one on the two other axes;
   transverse parts get a random sign. The covariance of component ``c`` at separation
   ``r = (r1, r2, r3)`` (along, across, vertical) is then, exactly in expectation,

       R_c(r) = sigma_c^2 rho_c1(r1) rho_c2(r2) rho_c3(r3),  rho_ci = f if i == c else g

   (see :meth:`WindField.turbulence_covariance`). Along the wind this is the Dryden
   correlation (``f`` for ``u``, ``g`` for ``v`` and ``w``), so the 1-D spectra seen
   along the wind are exactly the standard's; across the wind and vertically each
   component decorrelates with the form isotropic turbulence would give it (longitudinal
   for the component parallel to the separation, lateral otherwise). The three
   components are mutually uncorrelated. The field is not divergence-free. The point
   variance is ``sigma_c^2`` in expectation over seeds, and the spatial variance of one
   realisation is exactly ``sigma_c^2``; a single point is a sum of ``M`` cosines, close
   to Gaussian for ``M = 64``.

   MIL-HDBK-1797 states ``L_v = L_u / 2`` and ``L_w = h / 2`` but writes its spectra with
   ``2 L_v`` and ``2 L_w`` (``Phi_v = sigma_v^2 (2 L_v / pi) (1 + 12 (L_v K)^2) /
   (1 + 4 (L_v K)^2)^2``), so its velocity field is the same as MIL-F-8785C's; the lengths
   that enter the spectra above are :attr:`DrydenParameters.spectral_lengths_m`.
3. Discrete 1-cosine gusts. A gust front travels horizontally along ``n`` (from
   ``heading_deg``) at speed ``c``; at ``(t, p)`` the distance into the gust is
   ``s = c (t - t0) - n . (p - p0)`` and the velocity is
   ``(V_m / 2) (1 - cos(pi s / d_m)) d`` for ``0 <= s <= 2 d_m``, else zero, with ``d`` the
   normalised ``direction``. Drones further along ``n`` meet it later. ``c`` defaults to
   ``mean_speed_mps`` (the mean wind at ``ref_height_m``), or to
   :data:`DEFAULT_GUST_FRONT_SPEED_MPS` when that is zero.

Determinism: draws come from ``numpy.random.default_rng(seed)`` in a fixed order, so the
same ``(config, seed)`` gives bit-identical packed arrays in every process on the same
machine and numpy build (across machines, to rounding), and :func:`wind_kernel` is the
only implementation of the field (``WindField.velocity`` loops over points calling it),
so numpy and JIT paths agree. The mode sum uses :func:`fast_cos` (branch-free
arithmetic, 2.3e-16 absolute) rather than libm's cos, so the compiler vectorises it.

The paper's test signal :func:`paper_signal` lives here too; it is not an air velocity
(the simulator injects it as an x-axis acceleration).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from swarm.ranges import check_ranges, spec

FT_M = 0.3048  # one foot [m]
DEFAULT_GUST_FRONT_SPEED_MPS = 5.0  # gust front speed when unset and the mean wind is 0 [m/s]
POWER_LAW_MIN_ALTITUDE_M = 0.1  # altitude clamp for the power-law profile [m]
DRYDEN_MIN_ALTITUDE_FT = 10.0  # below this the low-altitude formulas degenerate [ft]
DRYDEN_MAX_ALTITUDE_FT = 1000.0  # top of the low-altitude model [ft]

SHEAR_MODELS = ("none", "power", "log")
TURBULENCE_MODELS = ("none", "dryden")
DRYDEN_STANDARDS = ("MIL-F-8785C", "MIL-HDBK-1797")

# ---------------------------------------------------------------------------------------
# Packed layout, read by wind_kernel. All arrays float64, C-contiguous, read-only.
#
# params (N_PARAMS,):
#   [0] e1x          mean-wind unit vector x = cos(direction)          [-]
#   [1] e1y          mean-wind unit vector y = sin(direction)          [-]
#   [2] u_ref        mean wind speed at ref_height_m                   [m/s]
#   [3] shear        0 none, 1 power, 2 log                            [-]
#   [4] h_ref        reference height                                  [m]
#   [5] alpha        power-law exponent                                [-]
#   [6] z0           log-profile roughness length                      [m]
#   [7] h_min        altitude clamp of the active profile              [m]
#   [8] inv_log_ref  1 / ln(h_ref / z0)                                [-]
#   [9] adv_x        turbulence advection velocity x                   [m/s]
#  [10] adv_y        turbulence advection velocity y                   [m/s]
#  [11] layout       PACK_LAYOUT_VERSION                               [-]
#
# modes (MODE_COLUMNS, 3 M), one column per mode (so each quantity is contiguous and the
# mode sum vectorises), columns [0, M) the u modes, [M, 2 M) v, [2 M, 3 M) w:
#   [0:3] kx, ky, kz     inertial wavevector                           [rad/m]
#   [3]   phase          phi_j                                         [rad]
#   [4]   a              amplitude sqrt(2 sigma_c^2 / M)               [m/s]
#   (0 columns when turbulence is off or sigma is zero). The kernel sums u, v, w in the
#   wind frame and rotates once with e1 = params[0:2], e2 = (-e1y, e1x), e3 = z.
#
# gusts (G, GUST_COLUMNS), one row per gust:
#   [0]    t0            start time                                    [s]
#   [1:4]  ox, oy, oz    where the front is at t0                      [m]
#   [4:7]  nx, ny, nz    unit travel direction (nz = 0)                [-]
#   [7]    c             front speed                                   [m/s]
#   [8:11] hx, hy, hz    (V_m / 2) times the unit gust direction       [m/s]
#   [11]   two_d         2 d_m, the gust length                        [m]
#   [12]   pi_over_d     pi / d_m                                      [rad/m]
# ---------------------------------------------------------------------------------------
PACK_LAYOUT_VERSION = 2
N_PARAMS = 12
MODE_COLUMNS = 5
GUST_COLUMNS = 13
_SHEAR_CODE = {"none": 0.0, "power": 1.0, "log": 2.0}


def _fail(name: str, message: str) -> None:
    raise ValueError(f"{name}: {message}")


def _check_finite(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        _fail(name, f"expected a number, got {value!r}")
    number = float(value)  # type: ignore[arg-type]
    if not math.isfinite(number):
        _fail(name, f"expected a finite number, got {value!r}")
    return number


def _check_choice(name: str, value: object, choices: tuple[str, ...]) -> None:
    if value not in choices:
        listed = ", ".join(repr(c) for c in choices)
        _fail(name, f"expected one of {listed}, got {value!r}")


def _check_vector3(name: str, value: object) -> tuple[float, float, float]:
    if isinstance(value, str) or not hasattr(value, "__len__") or len(value) != 3:  # type: ignore[arg-type]
        _fail(name, f"expected 3 numbers, got {value!r}")
    x, y, z = (_check_finite(name, v) for v in value)  # type: ignore[union-attr]
    return (x, y, z)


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

    def __post_init__(self) -> None:
        _check_finite("start_s", self.start_s)
        object.__setattr__(self, "origin_m", _check_vector3("origin_m", self.origin_m))
        _check_finite("heading_deg", self.heading_deg)
        if self.speed_mps is not None and _check_finite("speed_mps", self.speed_mps) <= 0:
            _fail("speed_mps", f"must be > 0 [m/s] or None, got {self.speed_mps!r}")
        if _check_finite("amplitude_mps", self.amplitude_mps) < 0:
            _fail("amplitude_mps", f"must be >= 0 [m/s], got {self.amplitude_mps!r}")
        direction = _check_vector3("direction", self.direction)
        if math.hypot(*direction) == 0.0:
            _fail("direction", f"must be a non-zero vector, got {self.direction!r}")
        object.__setattr__(self, "direction", direction)
        if _check_finite("half_length_m", self.half_length_m) <= 0:
            _fail("half_length_m", f"must be > 0 [m], got {self.half_length_m!r}")
        check_ranges(self)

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


@dataclass(frozen=True)
class WindConfig:
    """The whole wind field: mean wind, shear, turbulence and gusts."""

    # Ranges: beyond 50 m/s of wind (a hurricane is 33) no small quadrotor flies.
    mean_speed_mps: float = spec(0.0, lo=0.0, hi=50.0, unit="m/s",  # [m/s]
                                 doc="mean wind at ref_height_m")
    direction_deg: float = spec(0.0, lo=-360.0, hi=360.0, unit="deg",  # [deg]
                                doc="direction the wind blows TOWARD, from +x toward +y")
    shear: str = spec("none", choices=SHEAR_MODELS,  # "none" | "power" | "log"
                      doc="mean-wind profile with altitude")
    ref_height_m: float = spec(6.096, lo=0.1, hi=1e4, unit="m",  # [m]
                               doc="height where the mean speed is mean_speed_mps (20 ft)")
    shear_exponent: float = spec(1 / 7, lo=0.0, hi=1.0,  # power-law alpha [-]
                                 doc="power-law alpha")
    roughness_m: float = spec(0.046, lo=1e-5, hi=10.0, unit="m",  # z0 [m]
                              doc="log-profile z0 (open water 2e-4, city centre 2)")
    turbulence: str = spec("none", choices=TURBULENCE_MODELS,  # "none" | "dryden"
                           doc="turbulence model")
    standard: str = spec("MIL-F-8785C", choices=DRYDEN_STANDARDS,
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
    gusts: tuple[GustConfig, ...] = spec(  # a list or dicts are converted
        (), doc="discrete 1-cosine gusts")

    def __post_init__(self) -> None:
        if _check_finite("mean_speed_mps", self.mean_speed_mps) < 0:
            _fail("mean_speed_mps", f"must be >= 0 [m/s], got {self.mean_speed_mps!r}")
        _check_finite("direction_deg", self.direction_deg)
        _check_choice("shear", self.shear, SHEAR_MODELS)
        if _check_finite("ref_height_m", self.ref_height_m) <= 0:
            _fail("ref_height_m", f"must be > 0 [m], got {self.ref_height_m!r}")
        if _check_finite("shear_exponent", self.shear_exponent) < 0:
            _fail("shear_exponent", f"must be >= 0, got {self.shear_exponent!r}")
        if _check_finite("roughness_m", self.roughness_m) <= 0:
            _fail("roughness_m", f"must be > 0 [m], got {self.roughness_m!r}")
        if self.shear == "log" and self.roughness_m >= self.ref_height_m:
            _fail(
                "roughness_m",
                f"must be below ref_height_m ({self.ref_height_m!r} m) for the log profile, "
                f"got {self.roughness_m!r}",
            )
        _check_choice("turbulence", self.turbulence, TURBULENCE_MODELS)
        _check_choice("standard", self.standard, DRYDEN_STANDARDS)
        if _check_finite("w20_mps", self.w20_mps) < 0:
            _fail("w20_mps", f"must be >= 0 [m/s], got {self.w20_mps!r}")
        if _check_finite("turbulence_altitude_m", self.turbulence_altitude_m) <= 0:
            _fail("turbulence_altitude_m", f"must be > 0 [m], got {self.turbulence_altitude_m!r}")
        if isinstance(self.n_modes, bool) or not isinstance(self.n_modes, int | np.integer):
            _fail("n_modes", f"expected an integer, got {self.n_modes!r}")
        if self.n_modes < 1:
            _fail("n_modes", f"must be >= 1, got {self.n_modes!r}")
        if (
            self.advection_speed_mps is not None
            and _check_finite("advection_speed_mps", self.advection_speed_mps) < 0
        ):
            _fail(
                "advection_speed_mps",
                f"must be >= 0 [m/s] or None, got {self.advection_speed_mps!r}",
            )
        if isinstance(self.gusts, str | bytes) or not hasattr(self.gusts, "__iter__"):
            _fail("gusts", f"expected a sequence of GustConfig, got {self.gusts!r}")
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
                _fail(f"gusts[{i}]", f"expected a GustConfig, got {gust!r}")
            gusts.append(gust)
        object.__setattr__(self, "gusts", tuple(gusts))
        check_ranges(self)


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
    """Low-altitude Dryden intensities and length scales.

    Formulas in feet (h clamped to [10, 1000] ft, the range of the low-altitude model):
    ``sigma_w = 0.1 W20``, ``sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 h)^0.4``,
    ``L_u = h / (0.177 + 0.000823 h)^1.2``; MIL-F-8785C ``L_v = L_u``, ``L_w = h``;
    MIL-HDBK-1797 ``L_v = L_u / 2``, ``L_w = h / 2``.

    Args:
        altitude_m: Altitude above ground [m], > 0.
        w20_mps: Wind speed at 20 ft [m/s], >= 0.
        standard: "MIL-F-8785C" or "MIL-HDBK-1797".

    Returns:
        The intensities [m/s] and length scales [m], in SI units.

    Raises:
        ValueError: On an unknown standard or an out-of-range number.
    """
    _check_choice("standard", standard, DRYDEN_STANDARDS)
    if _check_finite("altitude_m", altitude_m) <= 0:
        _fail("altitude_m", f"must be > 0 [m], got {altitude_m!r}")
    if _check_finite("w20_mps", w20_mps) < 0:
        _fail("w20_mps", f"must be >= 0 [m/s], got {w20_mps!r}")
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


def _mean_speed_at(config: WindConfig, altitude_m: float) -> float:
    """Mean wind speed at one altitude (same formula as the kernel) [m/s]."""
    h = float(altitude_m)
    if config.shear == "power":
        h = max(h, POWER_LAW_MIN_ALTITUDE_M)
        return config.mean_speed_mps * (h / config.ref_height_m) ** config.shear_exponent
    if config.shear == "log":
        h = max(h, config.roughness_m)
        z0 = config.roughness_m
        return config.mean_speed_mps * math.log(h / z0) / math.log(config.ref_height_m / z0)
    return config.mean_speed_mps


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
    """

    def __init__(self, config: WindConfig, seed: int) -> None:
        if not isinstance(config, WindConfig):
            raise TypeError(f"config: expected a WindConfig, got {type(config).__name__}")
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            _fail("seed", f"expected a non-negative integer, got {seed!r}")
        self.config = config
        self.seed = int(seed)
        psi = math.radians(config.direction_deg)
        e1 = np.array([math.cos(psi), math.sin(psi), 0.0])
        e2 = np.array([-math.sin(psi), math.cos(psi), 0.0])
        e3 = np.array([0.0, 0.0, 1.0])
        self._axes = np.stack([e1, e2, e3])  # rows: along, across, vertical

        if config.advection_speed_mps is not None:
            adv_speed = float(config.advection_speed_mps)
        else:
            adv_speed = _mean_speed_at(config, config.turbulence_altitude_m)
        self._advection = _readonly(adv_speed * e1)

        self.dryden: DrydenParameters | None = None
        if config.turbulence == "dryden":
            self.dryden = dryden_parameters(
                config.turbulence_altitude_m, config.w20_mps, config.standard
            )
        modes = self._draw_modes()

        shear = config.shear
        h_min = {"none": 0.0, "power": POWER_LAW_MIN_ALTITUDE_M, "log": config.roughness_m}[shear]
        inv_log_ref = 0.0  # only the log profile uses it; z0 < h_ref is checked only there
        if shear == "log":
            inv_log_ref = 1.0 / math.log(config.ref_height_m / config.roughness_m)
        params = np.array(
            [
                e1[0],
                e1[1],
                config.mean_speed_mps,
                _SHEAR_CODE[shear],
                config.ref_height_m,
                config.shear_exponent,
                config.roughness_m,
                h_min,
                inv_log_ref,
                self._advection[0],
                self._advection[1],
                float(PACK_LAYOUT_VERSION),
            ]
        )
        assert params.shape == (N_PARAMS,)

        rows = []
        speeds = []
        for gust in config.gusts:
            if gust.speed_mps is not None:
                speed = float(gust.speed_mps)
            elif config.mean_speed_mps > 0:
                speed = float(config.mean_speed_mps)
            else:
                speed = DEFAULT_GUST_FRONT_SPEED_MPS
            speeds.append(speed)
            half = 0.5 * gust.amplitude_mps
            d = gust.unit_direction
            rows.append(
                [
                    gust.start_s,
                    *gust.origin_m,
                    *gust.travel_direction,
                    speed,
                    half * d[0],
                    half * d[1],
                    half * d[2],
                    2.0 * gust.half_length_m,
                    math.pi / gust.half_length_m,
                ]
            )
        gusts = np.array(rows, dtype=np.float64).reshape(len(rows), GUST_COLUMNS)
        self.gust_speeds: tuple[float, ...] = tuple(speeds)
        self._packed = (_readonly(params), _readonly(modes), _readonly(gusts))

    def _draw_modes(self) -> np.ndarray:
        """Draw the Fourier modes; shape (MODE_COLUMNS, 3 M), or (MODE_COLUMNS, 0)."""
        if self.dryden is None or max(self.dryden.sigmas) == 0.0:
            return np.zeros((MODE_COLUMNS, 0))
        m = self.config.n_modes
        rng = np.random.default_rng(self.seed)
        amplitude_scale = math.sqrt(2.0 / m)
        blocks = []
        for comp, (sigma, length) in enumerate(
            zip(self.dryden.sigmas, self.dryden.spectral_lengths_m, strict=True)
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
            block[:, 0:3] = k_local @ self._axes  # k1 e1 + k2 e2 + k3 e3
            block[:, 3] = phase
            block[:, 4] = amplitude_scale * sigma
            blocks.append(block)
        return np.concatenate(blocks).T

    @property
    def packed(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Packed (params (N_PARAMS,), modes (5, 3 M), gusts (G, 13)) for :func:`wind_kernel`.

        Float64, C-contiguous, read-only; the same objects on every access. The layout is
        documented at the top of this module.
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
        _velocity_batch(float(t), flat, params, modes, gusts, which, out)
        return out.reshape(pos.shape)

    def velocity(self, t: float, positions: np.ndarray) -> np.ndarray:
        """Air velocity, all sources summed.

        Args:
            t: Time [s].
            positions: Points, shape (3,) or (N, 3) (any leading shape) [m].

        Returns:
            Air velocity, same shape as ``positions`` [m/s].
        """
        return self._evaluate(t, positions, _ALL)

    def mean(self, positions: np.ndarray) -> np.ndarray:
        """Mean wind with shear, same shape as ``positions`` (3,) or (N, 3) [m/s]."""
        return self._evaluate(0.0, positions, _MEAN)

    def turbulence(self, t: float, positions: np.ndarray) -> np.ndarray:
        """Turbulence, same shape as ``positions`` (3,) or (N, 3) [m/s]."""
        return self._evaluate(t, positions, _TURBULENCE)

    def gusts(self, t: float, positions: np.ndarray) -> np.ndarray:
        """Discrete gusts, same shape as ``positions`` (3,) or (N, 3) [m/s]."""
        return self._evaluate(t, positions, _GUSTS)

    def turbulence_covariance(self, separation: np.ndarray) -> np.ndarray:
        """Model covariance of the (u, v, w) turbulence components at a separation.

        ``R_c(r) = sigma_c^2 rho_c1(r1) rho_c2(r2) rho_c3(r3)`` with ``rho = f`` on the
        component's own axis and ``g`` on the others (module docstring).

        Args:
            separation: Separation vectors in the inertial frame, shape (..., 3) [m].

        Returns:
            Covariances of (u, v, w), shape (..., 3) [(m/s)^2]; zeros if turbulence is off.
        """
        sep = np.asarray(separation, dtype=float)
        local = sep @ self._axes.T  # (..., 3): along, across, vertical
        out = np.zeros(sep.shape)
        if self.dryden is None:
            return out
        for comp, (sigma, length) in enumerate(
            zip(self.dryden.sigmas, self.dryden.spectral_lengths_m, strict=True)
        ):
            rho = np.ones(sep.shape[:-1])
            for axis in range(3):
                corr = longitudinal_correlation if axis == comp else lateral_correlation
                rho = rho * corr(local[..., axis], length)
            out[..., comp] = sigma**2 * rho
        return out


# --- the JIT kernel: the one implementation of the field ----------------------------------

_MEAN = 1
_TURBULENCE = 2
_GUSTS = 4
_ALL = _MEAN | _TURBULENCE | _GUSTS

# fast_cos: Cody-Waite reduction by pi/2 (a 33-bit head, so q * _PIO2_HI is exact for
# |q| < 2^20, i.e. |x| < 1.6e6 rad) and the fdlibm minimax polynomials for sin and cos
# on [-pi/4, pi/4]; the quadrant is picked with selects, not a data-dependent branch.
_INV_PIO2 = 6.36619772367581382433e-01  # 2 / pi
_PIO2_HI = 1.57079632673412561417e00  # first 33 bits of pi / 2
_PIO2_LO = 6.07710050650619224932e-11  # pi / 2 - _PIO2_HI
_C1 = 4.16666666666666019037e-02
_C2 = -1.38888888888741095749e-03
_C3 = 2.48015872894767294178e-05
_C4 = -2.75573143513906633035e-07
_C5 = 2.08757232129817482790e-09
_C6 = -1.13596475577881948265e-11
_S1 = -1.66666666666666324348e-01
_S2 = 8.33333333332248946124e-03
_S3 = -1.98412698298579493134e-04
_S4 = 2.75573137070700676789e-06
_S5 = -2.50507602534068634195e-08
_S6 = 1.58969099521155010221e-10


@numba.njit(cache=True, fastmath=False)
def fast_cos(x: float) -> float:
    """cos(x) within 2.3e-16 absolute for |x| < 1.6e6, about 2.5x faster than libm here.

    The turbulence sum is 3 M cosines of unrelated arguments, where libm's branches
    mispredict; this one is branch-free arithmetic (and independent of the libm build).
    """
    q = math.floor(x * _INV_PIO2 + 0.5)
    r = (x - q * _PIO2_HI) - q * _PIO2_LO
    z = r * r
    c = 1.0 - 0.5 * z + z * z * (_C1 + z * (_C2 + z * (_C3 + z * (_C4 + z * (_C5 + z * _C6)))))
    s = r + r * z * (_S1 + z * (_S2 + z * (_S3 + z * (_S4 + z * (_S5 + z * _S6)))))
    n = q - 4.0 * math.floor(q * 0.25)  # q mod 4, kept a float: the loop vectorises
    # cos(r + n pi / 2) = c, -s, -c, s
    v = s if (n == 1.0 or n == 3.0) else c
    return -v if (n == 1.0 or n == 2.0) else v


@numba.njit(cache=True, fastmath=False)
def _mean_kernel(pz: float, params: np.ndarray) -> tuple[float, float, float]:
    speed = params[2]
    if speed == 0.0:
        return 0.0, 0.0, 0.0
    shear = params[3]
    if shear == 1.0:
        h = max(pz, params[7])
        speed = speed * (h / params[4]) ** params[5]
    elif shear == 2.0:
        h = max(pz, params[7])
        speed = speed * math.log(h / params[6]) * params[8]
    return speed * params[0], speed * params[1], 0.0


@numba.njit(cache=True, fastmath=False)
def _turbulence_kernel(
    t: float, px: float, py: float, pz: float, params: np.ndarray, modes: np.ndarray
) -> tuple[float, float, float]:
    n = modes.shape[1] // 3
    if n == 0:
        return 0.0, 0.0, 0.0
    xs = px - params[9] * t
    ys = py - params[10] * t
    terms = np.empty(n)
    u = _mode_sum(xs, ys, pz, modes, 0, n, terms)  # along the wind
    v = _mode_sum(xs, ys, pz, modes, n, 2 * n, terms)  # across
    w = _mode_sum(xs, ys, pz, modes, 2 * n, 3 * n, terms)  # vertical
    e1x = params[0]
    e1y = params[1]
    return e1x * u - e1y * v, e1y * u + e1x * v, w


@numba.njit(cache=True, fastmath=False)
def _mode_sum(xs: float, ys: float, zs: float, modes: np.ndarray, start: int, stop: int,
              terms: np.ndarray) -> float:
    # The terms first, then their sum in order: the first loop vectorises (an in-order
    # float sum cannot), 2x faster here with the same result to the bit.
    for j in range(start, stop):
        theta = modes[0, j] * xs + modes[1, j] * ys + modes[2, j] * zs + modes[3, j]
        terms[j - start] = modes[4, j] * fast_cos(theta)
    acc = 0.0
    for j in range(stop - start):
        acc += terms[j]
    return acc


@numba.njit(cache=True, fastmath=False)
def _gust_kernel(
    t: float, px: float, py: float, pz: float, gusts: np.ndarray
) -> tuple[float, float, float]:
    vx = 0.0
    vy = 0.0
    vz = 0.0
    for g in range(gusts.shape[0]):
        s = gusts[g, 7] * (t - gusts[g, 0]) - (
            gusts[g, 4] * (px - gusts[g, 1])
            + gusts[g, 5] * (py - gusts[g, 2])
            + gusts[g, 6] * (pz - gusts[g, 3])
        )
        if s >= 0.0 and s <= gusts[g, 11]:
            shape = 1.0 - math.cos(s * gusts[g, 12])
            vx += gusts[g, 8] * shape
            vy += gusts[g, 9] * shape
            vz += gusts[g, 10] * shape
    return vx, vy, vz


@numba.njit(cache=True, fastmath=False)
def wind_kernel(
    t: float,
    px: float,
    py: float,
    pz: float,
    params: np.ndarray,
    modes: np.ndarray,
    gusts: np.ndarray,
) -> tuple[float, float, float]:
    """Air velocity at one point: mean + turbulence + gusts. No allocation.

    Args:
        t: Time [s].
        px: Position x [m].
        py: Position y [m].
        pz: Position z, the altitude [m].
        params: Packed parameters, shape (N_PARAMS,) (see the layout above).
        modes: Packed Fourier modes, shape (MODE_COLUMNS, 3 M).
        gusts: Packed gusts, shape (G, GUST_COLUMNS).

    Returns:
        (vx, vy, vz), the air velocity in the inertial frame [m/s].
    """
    mx, my, mz = _mean_kernel(pz, params)
    tx, ty, tz = _turbulence_kernel(t, px, py, pz, params, modes)
    gx, gy, gz = _gust_kernel(t, px, py, pz, gusts)
    return mx + tx + gx, my + ty + gy, mz + tz + gz


@numba.njit(cache=True, fastmath=False)
def _velocity_batch(
    t: float,
    positions: np.ndarray,
    params: np.ndarray,
    modes: np.ndarray,
    gusts: np.ndarray,
    which: int,
    out: np.ndarray,
) -> None:
    for i in range(positions.shape[0]):
        px = positions[i, 0]
        py = positions[i, 1]
        pz = positions[i, 2]
        if which == _ALL:
            vx, vy, vz = wind_kernel(t, px, py, pz, params, modes, gusts)
        else:
            vx = 0.0
            vy = 0.0
            vz = 0.0
            if which & _MEAN:
                ax, ay, az = _mean_kernel(pz, params)
                vx += ax
                vy += ay
                vz += az
            if which & _TURBULENCE:
                ax, ay, az = _turbulence_kernel(t, px, py, pz, params, modes)
                vx += ax
                vy += ay
                vz += az
            if which & _GUSTS:
                ax, ay, az = _gust_kernel(t, px, py, pz, gusts)
                vx += ax
                vy += ay
                vz += az
        out[i, 0] = vx
        out[i, 1] = vy
        out[i, 2] = vz


# --- the paper's test signal ----------------------------------------------------------------


def paper_signal(t: float | np.ndarray) -> float | np.ndarray:
    """The paper's disturbance test signal (an x-axis acceleration, not an air velocity).

    ``d(t) = 0.2 sgn(sin(0.5 t)) + cos(0.6 t) + cos(0.7 t) + 0.5 sgn(sin t)``, ``sgn(0) = 0``.

    Args:
        t: Time [s], a float or an array of any shape.

    Returns:
        d(t), a float for a scalar input, else an array of the shape of ``t`` [m/s^2].
    """
    ts = np.asarray(t, dtype=np.float64)
    d = (
        0.2 * np.sign(np.sin(0.5 * ts))
        + np.cos(0.6 * ts)
        + np.cos(0.7 * ts)
        + 0.5 * np.sign(np.sin(ts))
    )
    if d.ndim == 0:
        return float(d)
    return d


@numba.njit(cache=True, fastmath=False)
def paper_signal_kernel(t: float) -> float:
    """JIT twin of :func:`paper_signal` for one time [s] -> d(t) [m/s^2]."""
    return (
        0.2 * np.sign(math.sin(0.5 * t))
        + math.cos(0.6 * t)
        + math.cos(0.7 * t)
        + 0.5 * np.sign(math.sin(t))
    )
