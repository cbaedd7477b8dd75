"""Roll-loop margins: closed forms, and the figures agree with each other."""

from __future__ import annotations

import json
import math
from pathlib import Path

import control as ct
import numpy as np
import pytest

from swarm import rundir
from swarm.control.ladrc import LadrcGains
from swarm.dynamics import Vehicle
from swarm.margins import ladrc_controller, loop_figures, ms_lower_bound_db, roll_margins, table
from swarm.scenario import load_scenario

SCENARIO = Path(__file__).resolve().parent.parent / "scenarios" / "paper_step.toml"


def test_pd_on_a_double_integrator_has_the_closed_form_phase_margin():
    # L = (kp + kd s) / s^2: crossover w^4 = kp^2 + kd^2 w^2, PM = atan(kd w / kp).
    kp = kd = 15.0
    w = math.sqrt((kd**2 + math.sqrt(kd**4 + 4 * kp**2)) / 2)
    f = loop_figures(ct.tf([kd, kp], [1.0, 0.0, 0.0]))
    assert f["gain_crossover_rad_s"] == pytest.approx(w, rel=1e-6)
    assert f["phase_margin_deg"] == pytest.approx(math.degrees(math.atan(kd * w / kp)), rel=1e-6)


def test_ladrc_closed_loop_poles_are_minus_wc_twice_and_minus_wo_three_times():
    g = LadrcGains(omega_c=30.0, omega_o=90.0)
    iy = 1.25e-3
    loop = ladrc_controller(g, 1.0 / iy) * ct.tf([1.0 / iy], [1.0, 0.0, 0.0])
    poles = np.sort(ct.poles(ct.feedback(loop, 1)).real)
    np.testing.assert_allclose(poles, [-90.0] * 3 + [-30.0] * 2, rtol=2e-3)


@pytest.mark.parametrize("channel", ["z", "theta", "phi", "psi"])
def test_ladrc_closed_loop_polynomial_is_the_bandwidths_for_every_channel(channel):
    # The characteristic polynomial (well-conditioned, unlike a triple root) is
    # (s + wc)^2 (s + wo)^3 exactly, whatever b0: the LESO + law on a matching plant.
    g = getattr(load_scenario(SCENARIO).controller.ladrc, channel)
    b0 = 800.0
    plant = ct.ss([[0.0, 1.0], [0.0, 0.0]], [[0.0], [b0]], [[1.0, 0.0]], 0.0)
    closed = ct.feedback(ct.series(ladrc_controller(g, b0), plant), 1)
    want = np.poly([-g.omega_c] * 2 + [-g.omega_o] * 3)
    np.testing.assert_allclose(np.poly(closed.A), want, rtol=1e-8)


def test_no_crossover_is_an_infinite_margin_and_null_in_the_json():
    s = load_scenario(SCENARIO)
    res = roll_margins(s.vehicle, s.controller.ladrc.phi, s.controller.pd.kp,
                       s.controller.pd.kd, s.dt_s)
    bare = res["pd"]["bare"]  # (kp + kd s) / s^2: the phase never reaches -180 deg
    assert math.isinf(bare["gain_margin_db"]) and math.isnan(bare["phase_crossover_rad_s"])
    # GM / (GM - 1) -> 1 as GM -> inf; and sup |S| >= |S(inf)| = 1: both 0 dB, not below.
    assert bare["sensitivity_peak_bound_db"] == 0.0 == ms_lower_bound_db(None)
    assert bare["sensitivity_peak_db"] >= 0.0
    back = json.loads(rundir.dumps(res))
    assert back["pd"]["bare"]["gain_margin_db"] is None
    assert back["pd"]["bare"]["phase_crossover_rad_s"] is None
    assert table(back) == table(res)
    row = next(r for r in table(back).splitlines() if r.startswith("pd / bare"))
    assert row.split()[3] == "inf"


def test_every_stable_case_respects_the_gain_margin_bound_on_the_sensitivity_peak():
    res = roll_margins(Vehicle(), LadrcGains(30.0, 90.0), 15.0, 15.0, motor_tau_s=0.005)
    for name in ("ladrc", "pd"):
        for f in res[name].values():
            assert f["stable"]
            if math.isfinite(f["gain_margin_db"]):
                assert f["sensitivity_peak_db"] >= ms_lower_bound_db(f["gain_margin_db"]) - 1e-6
            pm = math.radians(f["phase_margin_deg"])
            assert pm >= 2 * math.asin(1 / (2 * 10 ** (f["sensitivity_peak_db"] / 20))) - 1e-6
    # The paper's own figures break the gain-margin bound.
    assert res["paper_consistent"] == {"ladrc": False, "pd": False}


def test_a_slow_motor_destabilises_the_papers_ladrc_bandwidths():
    res = roll_margins(Vehicle(), LadrcGains(30.0, 90.0), 15.0, 15.0, motor_tau_s=0.02)
    assert not res["ladrc"]["delay_and_motor_lag"]["stable"]
    assert res["pd"]["delay_and_motor_lag"]["stable"]
