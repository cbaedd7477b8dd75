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

Sources, summed by :func:`wind_kernel`, each with its formulas in its module:

1. Mean wind ``U(h) e1`` with a ``none``, ``power`` or ``log`` shear profile
   (:mod:`swarm.model.wind.shear`).
2. Dryden turbulence of MIL-F-8785C or MIL-HDBK-1797 at one altitude
   (:mod:`swarm.model.wind.spectra`: intensities, length scales, spectra), a frozen sum of
   random Fourier modes advected with the mean wind (:mod:`swarm.model.wind.modes`: the
   construction from the seed and the covariance it has).
3. Discrete 1-cosine gusts on travelling fronts (:mod:`swarm.model.wind.gusts`).

The other modules: :mod:`swarm.model.wind.config` (:class:`WindConfig`, the scenario's
``[wind]`` table), :mod:`swarm.model.wind.kernel` (the packed layout and the numba kernels,
the only implementation of the field), :mod:`swarm.model.wind.field` (:class:`WindField`,
which packs the arrays and evaluates them), :mod:`swarm.model.wind.paper` (the paper's test
signal :func:`paper_signal`, which is not an air velocity: the simulator injects it as
an x-axis acceleration).

Determinism: draws come from ``numpy.random.default_rng(seed)`` in a fixed order, so the
same ``(config, seed)`` gives bit-identical packed arrays in every process on the same
machine and numpy build (across machines, to rounding), and :func:`wind_kernel` is the
only implementation of the field (``WindField.velocity`` loops over points calling it),
so numpy and JIT paths agree.
"""

from __future__ import annotations

from swarm.model.wind.config import WindConfig
from swarm.model.wind.field import WindField
from swarm.model.wind.gusts import DEFAULT_GUST_FRONT_SPEED_MPS, GustConfig
from swarm.model.wind.kernel import (
    GUST_COLUMNS,
    MODE_COLUMNS,
    N_PARAMS,
    PACK_LAYOUT_VERSION,
    fast_cos,
    wind_kernel,
)
from swarm.model.wind.paper import paper_signal, paper_signal_kernel
from swarm.model.wind.shear import POWER_LAW_MIN_ALTITUDE_M, SHEAR_MODELS
from swarm.model.wind.spectra import (
    DRYDEN_MAX_ALTITUDE_FT,
    DRYDEN_MIN_ALTITUDE_FT,
    DRYDEN_STANDARDS,
    FT_M,
    TURBULENCE_MODELS,
    DrydenParameters,
    dryden_parameters,
    dryden_spectra,
    lateral_correlation,
    longitudinal_correlation,
)

__all__ = [
    "DEFAULT_GUST_FRONT_SPEED_MPS",
    "DRYDEN_MAX_ALTITUDE_FT",
    "DRYDEN_MIN_ALTITUDE_FT",
    "DRYDEN_STANDARDS",
    "FT_M",
    "GUST_COLUMNS",
    "MODE_COLUMNS",
    "N_PARAMS",
    "PACK_LAYOUT_VERSION",
    "POWER_LAW_MIN_ALTITUDE_M",
    "SHEAR_MODELS",
    "TURBULENCE_MODELS",
    "DrydenParameters",
    "GustConfig",
    "WindConfig",
    "WindField",
    "dryden_parameters",
    "dryden_spectra",
    "fast_cos",
    "lateral_correlation",
    "longitudinal_correlation",
    "paper_signal",
    "paper_signal_kernel",
    "wind_kernel",
]
