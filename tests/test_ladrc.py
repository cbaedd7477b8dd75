"""LADRC: the observer converges, the loop's poles sit where the bandwidths put them."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from swarm.analysis import metrics
from swarm.control.ladrc import LadrcGains, initial_state, step

DT = 1e-3


def plant_step(y: float, v: float, u: float, b: float, d: float) -> tuple[float, float]:
    """Exact ZOH step of y'' = d + b u."""
    a = d + b * u
    return y + DT * v + 0.5 * DT**2 * a, v + DT * a


def test_observer_third_state_converges_to_a_constant_disturbance():
    g = LadrcGains(omega_c=10.0, omega_o=40.0, b0=2.0)
    z = initial_state(np.array(0.0))
    y, v, d = 0.0, 0.0, 3.0
    for _ in range(3000):
        z, u = step(z, y, 1.0, g, DT)
        y, v = plant_step(y, v, float(u), 2.0, d)
    assert abs(z[2] - d) < 1e-6
    assert abs(y - 1.0) < 1e-6


def closed_loop_matrix(g: LadrcGains) -> np.ndarray:
    """The linear map (y, v, z1, z2, z3) -> next, found column by column (it is linear)."""
    def advance(s):
        z, u = step(s[2:], s[0], 0.0, g, DT)
        y, v = plant_step(s[0], s[1], float(u), g.b0, 0.0)
        return np.array([y, v, *z])

    return np.stack([advance(e) for e in np.eye(5)], axis=1)


@pytest.mark.parametrize(("wc", "wo"), [(30.0, 90.0), (15.0, 45.0), (2.99, 10.0)])
def test_closed_loop_poles_are_where_the_bandwidths_put_them(wc, wo):
    g = LadrcGains(omega_c=wc, omega_o=wo, b0=800.0)
    eig = np.linalg.eigvals(closed_loop_matrix(g))
    # Separation: controller poles of the sampled double integrator under u = -K x ...
    phi = np.array([[1.0, DT], [0.0, 1.0]])
    gam = np.array([[0.5 * DT**2], [DT]])
    ctrl = np.linalg.eigvals(phi - gam @ np.array([[wc**2, 2 * wc]]))
    # ... and the observer's triple pole at exp(-wo T).
    beta = math.exp(-wo * DT)
    expected = np.concatenate([ctrl, [beta] * 3])
    for e in expected:
        assert np.min(np.abs(eig - e)) < 1e-4
    # In continuous time: the observer's triple pole at -wo, and a controller pair whose
    # sum and product are those of (s + wc)^2 up to the sampling (the double pole splits).
    s = np.sort(np.abs((np.log(eig.astype(complex)) / DT).real))
    assert s[2:] == pytest.approx([wo] * 3, rel=1e-3)
    assert s[0] + s[1] == pytest.approx(2 * wc, rel=0.03)
    assert s[0] * s[1] == pytest.approx(wc**2, rel=0.05)


def test_gains_are_the_bandwidth_parameterisation():
    g = LadrcGains(omega_c=30.0, omega_o=90.0)
    assert g.kp == 900.0 and g.kd == 60.0
    l1, l2, l3 = g.observer_gains(DT)
    beta = math.exp(-0.09)
    assert l1 == pytest.approx(1 - beta**3)
    # As T -> 0 the discrete gains approach the continuous ones times T.
    t = 1e-6
    l1, l2, l3 = g.observer_gains(t)
    assert (l1 / t, l2 / t, l3 / t) == pytest.approx((3 * 90, 3 * 90**2, 90**3), rel=1e-3)


def test_settling_time_of_s2_15s_15_matches_its_analytic_value():
    p1, p2 = np.roots([1.0, 15.0, 15.0]).real

    def y(t):
        return 1 - (p2 * np.exp(p1 * t) - p1 * np.exp(p2 * t)) / (p2 - p1)

    t_true = brentq(lambda t: y(t) - 0.98, 0.1, 20.0)  # overdamped: monotone
    t = np.arange(0.0, 20.0, DT)
    t_meas = metrics.settling_time(t, y(t), 1.0, start=0.0)
    assert abs(t_meas - t_true) <= DT
    # The slow pole rules: 1 - y ~ p2/(p2 - p1) exp(p1 t), the fast term long gone.
    slow, fast = max(p1, p2), min(p1, p2)
    assert t_true == pytest.approx(math.log(50 * fast / (fast - slow)) / -slow, abs=1e-6)


def test_wc_not_below_wo_warns():
    with pytest.warns(UserWarning, match="omega_c"):
        LadrcGains(omega_c=50.0, omega_o=40.0)
    with pytest.raises(ValueError, match="omega_o"):
        LadrcGains(omega_c=5.0, omega_o=0.0)
