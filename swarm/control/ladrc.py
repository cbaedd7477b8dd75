"""Linear ADRC for a second-order channel ``y'' = f + a_known + b0 u``.

The law is the standard bandwidth-parameterised one (Gao 2003)::

    u = (wc^2 (r - z1) + 2 wc (r' - z2) + r'' - z3 - a_known) / b0

The paper prints ``u3 = I_y (kp (phi_d - z1) - kd z2 - z3 / b0)``, which is
dimensionally inconsistent (``z3`` is an acceleration, ``I_y z3 / b0`` is not a
torque); we use the standard form above, which is what the paper's closed-loop claim
``G_cl = wc^2 / (s^2 + 2 wc s + wc^2)`` requires.

The observer is the third-order LESO with its poles at ``-wo``, discretised as the
"current" discrete observer of Herbst (2013, "A simulative study on active disturbance
rejection control as a control tool for practitioners"): the correction uses the
measurement of this sample, the prediction uses the exact zero-order-hold model of the
chain of integrators. Its error dynamics have a triple pole at ``beta = exp(-wo T)``:

    l1 = 1 - beta^3,  l2 = 3/(2T) (1 - beta)^2 (1 + beta),  l3 = (1 - beta)^3 / T^2

The observer is fed the input that was actually applied (after rotor saturation), so
saturation does not wind the estimate up.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numba
import numpy as np

from swarm.ranges import check_ranges, spec


@dataclass(frozen=True)
class LadrcGains:
    """Bandwidths of one LADRC channel."""

    omega_c: float = spec(lo=1e-2, hi=1e3, unit="rad/s",  # [rad/s]
                          doc="controller bandwidth")
    omega_o: float = spec(lo=1e-2, hi=5e3, unit="rad/s",  # [rad/s]
                          doc="observer bandwidth")
    b0: float | None = spec(None, lo=-1e8, hi=1e8,  # [1/(kg m^2)] or [1/kg]
                            doc="input gain estimate; unset: nominal from the vehicle")

    def __post_init__(self) -> None:
        check_ranges(self)
        if self.b0 is not None and self.b0 == 0:
            raise ValueError("b0: must be non-zero")
        if self.omega_c >= self.omega_o:
            warnings.warn(f"omega_c: {self.omega_c} >= omega_o {self.omega_o}: the observer "
                          "should be faster than the controller (typically 3x)", stacklevel=2)

    @property
    def kp(self) -> float:
        """Proportional gain ``wc^2`` [1/s^2]."""
        return self.omega_c**2

    @property
    def kd(self) -> float:
        """Derivative gain ``2 wc`` [1/s]."""
        return 2.0 * self.omega_c

    def observer_gains(self, dt: float) -> tuple[float, float, float]:
        """Discrete current-observer gains ``(l1, l2, l3)`` for sample time ``dt`` [s]."""
        return observer_gains(self.omega_o, dt)


def observer_gains(omega_o: float, dt: float) -> tuple[float, float, float]:
    """The current observer's gains ``(l1, l2, l3)`` for bandwidth ``omega_o`` [rad/s] at
    sample time ``dt`` [s] (the module docstring's equations)."""
    beta = math.exp(-omega_o * dt)
    return (1.0 - beta**3,
            1.5 / dt * (1.0 - beta) ** 2 * (1.0 + beta),
            (1.0 - beta) ** 3 / dt**2)


@numba.njit(cache=True, error_model="numpy")
def correct_kernel(z: np.ndarray, i: int, y: float, l1: float, l2: float, l3: float) -> None:
    """Measurement update of the observer state ``z[i:i+3]`` in place."""
    e = y - z[i]
    z[i] += l1 * e
    z[i + 1] += l2 * e
    z[i + 2] += l3 * e


@numba.njit(cache=True, error_model="numpy")
def law_kernel(z: np.ndarray, i: int, r: float, rd: float, rdd: float, a_known: float,
               b0: float, wc: float) -> float:
    """The LADRC law on the corrected estimate ``z[i:i+3]``; returns ``u``."""
    return (wc * wc * (r - z[i]) + 2.0 * wc * (rd - z[i + 1]) + rdd - z[i + 2]
            - a_known) / b0


@numba.njit(cache=True, error_model="numpy")
def predict_kernel(z: np.ndarray, i: int, u: float, b0: float, a_known: float,
                   dt: float) -> None:
    """Time update of ``z[i:i+3]`` with the applied input ``u`` held over ``dt``."""
    acc = z[i + 2] + b0 * u + a_known
    z[i] += dt * z[i + 1] + 0.5 * dt * dt * acc
    z[i + 1] += dt * acc


@numba.njit(cache=True, error_model="numpy")
def _step_batch(z, y, r, gains, dt, u_out):
    for n in range(z.shape[0]):
        wc, b0, l1, l2, l3 = gains[n, 0], gains[n, 1], gains[n, 2], gains[n, 3], gains[n, 4]
        correct_kernel(z[n], 0, y[n], l1, l2, l3)
        u = law_kernel(z[n], 0, r[n], 0.0, 0.0, 0.0, b0, wc)
        predict_kernel(z[n], 0, u, b0, 0.0, dt)
        u_out[n] = u


def initial_state(measurement: np.ndarray) -> np.ndarray:
    """Observer state ``(..., 3)`` at rest at the first measurement ``(...,)``."""
    y = np.asarray(measurement, dtype=np.float64)
    z = np.zeros((*y.shape, 3))
    z[..., 0] = y
    return z


def step(state: np.ndarray, measurement: np.ndarray, reference: np.ndarray,
         gains: LadrcGains, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """One sample of an unsaturated LADRC channel (for analysis and tests).

    Args:
        state: observer states ``(..., 3)`` ``[z1, z2, z3]`` (predicted for this sample).
        measurement: ``y`` ``(...,)``.
        reference: ``r`` ``(...,)`` (its derivatives taken as zero).
        gains: the channel's gains; ``b0`` must be set.
        dt: sample time [s].

    Returns:
        ``(new_state, u)`` with shapes ``(..., 3)`` and ``(...,)``.
    """
    if gains.b0 is None:
        raise ValueError("b0: step() needs an explicit b0")
    z = np.array(state, dtype=np.float64, copy=True)
    batch = z.shape[:-1]
    flat = z.reshape(-1, 3)
    y = np.broadcast_to(np.asarray(measurement, dtype=np.float64), batch).reshape(-1)
    r = np.broadcast_to(np.asarray(reference, dtype=np.float64), batch).reshape(-1)
    g = np.tile([gains.omega_c, gains.b0, *gains.observer_gains(dt)], (flat.shape[0], 1))
    u = np.empty(flat.shape[0])
    _step_batch(flat, np.ascontiguousarray(y), np.ascontiguousarray(r), g, dt, u)
    return flat.reshape(z.shape), u.reshape(batch)
