"""The paper's disturbance test signal ``d(t)``, and its JIT twin.

It is not an air velocity: the simulator injects it as an x-axis acceleration
[m/s^2] (see ``[disturbance]`` in the scenario).
"""

from __future__ import annotations

import math

import numba
import numpy as np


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
