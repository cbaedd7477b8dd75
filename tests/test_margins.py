"""Margins: closed forms, the figures agree with each other, the sampled model flies as the
simulator does, and the JSON is strict."""

from __future__ import annotations

import json
import math
from pathlib import Path

import control as ct
import numpy as np
import pytest

from swarm import cli
from swarm.analysis import rundir
from swarm.analysis.margins.inner import (
    CASES,
    MODELS,
    inner_loops,
    inner_margins,
    inner_table,
    response,
)
from swarm.analysis.margins.inner import loop_figures as figures
from swarm.analysis.margins.model import (
    CHANNELS,
    LINEAR_KINDS,
    SAME_AS,
    channel_plant,
    closed_loop,
    controller_model,
    ladrc_model,
    linear_step,
    open_loop,
    plant_model,
    simulated_step,
    zoh_with_delay,
)
from swarm.analysis.margins.roll import (
    ladrc_controller,
    loop_figures,
    ms_lower_bound_db,
    roll_margins,
    table,
)
from swarm.control.ladrc import LadrcGains
from swarm.model.dynamics import Vehicle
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


# --- every inner loop, continuous and at the sample rate -------------------------------------

FIGURES = {"gm_db", "pm_deg", "w_pc_rad_s", "w_gc_rad_s", "dm", "dgm_db", "dpm_deg", "ms_db",
           "w_ms_rad_s", "mt_db", "w_mt_rad_s", "ms_bound_db", "stable", "pole_rate_1_s"}


@pytest.fixture(scope="module")
def every_loop(paper):
    return inner_margins(paper.controller, paper.vehicle, paper.dt_s, motor_tau_s=0.005)


def _double_integrator(b: float = 2.0):
    return np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [b]]), np.eye(2)


def test_zero_delay_sampling_is_python_controls_zoh():
    a, b, c = _double_integrator()
    ours = zoh_with_delay(a, b, c, 1e-3, 0.0)
    theirs = ct.c2d(ct.ss(a, b, c, np.zeros((2, 1))), 1e-3, "zoh")
    np.testing.assert_allclose(ours.A, theirs.A, atol=1e-15)
    np.testing.assert_allclose(ours.B, theirs.B, atol=1e-15)


@pytest.mark.parametrize("delay", [1e-3, 2.5e-3, 0.4e-3])
def test_a_sampled_delay_is_exact_at_the_samples(delay):
    # A step into y'' = b u delayed by tau: y(t) = b (t - tau)^2 / 2 after tau, exactly.
    b, dt = 2.0, 1e-3
    sys = zoh_with_delay(*_double_integrator(b), dt, delay)
    t = np.arange(20) * dt
    y = np.asarray(ct.forced_response(sys[0, 0], t, np.ones(20)).outputs).reshape(-1)
    want = b * np.clip(t - delay, 0.0, None) ** 2 / 2
    np.testing.assert_allclose(y, want, atol=1e-15)


def test_a_negative_delay_is_refused():
    with pytest.raises(ValueError, match="delay_s"):
        zoh_with_delay(*_double_integrator(), 1e-3, -1e-3)


def test_an_integrator_has_the_closed_form_disk_margin():
    # L = k/s: S - 1/2 = (s - k) / (2 (s + k)) has |.| = 1/2 at every w: alpha = 2 (the
    # largest there is: any gain, +-90 deg), and PM = 90 deg.
    f = figures(ct.ss(ct.tf([7.0], [1.0, 0.0])))
    assert f["dm"] == pytest.approx(2.0, rel=1e-9)
    assert f["pm_deg"] == pytest.approx(90.0, rel=1e-9)
    assert f["w_gc_rad_s"] == pytest.approx(7.0, rel=1e-9)


def test_the_discrete_ladrc_closed_loop_has_the_observer_poles_at_exp_minus_wo_t():
    # Separation: the current observer's error poles (beta = exp(-wo T), three times) and
    # the law's on the sampled plant, eig(Phi - Gamma [wc^2, 2 wc]).
    dt, b = 1e-3, 800.0
    g = LadrcGains(omega_c=30.0, omega_o=90.0)
    a, bb, c = _double_integrator(b)
    plant = zoh_with_delay(a, bb, c, dt, 0.0)
    cl = closed_loop(ladrc_model(g, b, dt), plant)
    law = plant.A - plant.B @ np.array([[g.kp, g.kd]]) / b
    want = np.concatenate([np.linalg.eigvals(law), [np.exp(-g.omega_o * dt)] * 3])
    got = np.linalg.eigvals(cl.A)
    # (a triple root moves by eps^(1/3): compare the characteristic polynomials)
    np.testing.assert_allclose(np.poly(got).real, np.poly(want).real, atol=1e-9)


@pytest.mark.parametrize("kind", LINEAR_KINDS)
def test_the_discrete_loop_tends_to_the_continuous_one_as_dt_shrinks(paper, kind):
    cont = figures(open_loop(controller_model(paper.controller, kind, "roll", paper.vehicle,
                                              None),
                             plant_model(channel_plant(paper.vehicle, "roll"), None)))
    errs = []
    for dt in (1e-3, 1e-4):
        disc = figures(open_loop(controller_model(paper.controller, kind, "roll",
                                                  paper.vehicle, dt),
                                 plant_model(channel_plant(paper.vehicle, "roll"), dt)))
        errs.append(abs(disc["pm_deg"] - cont["pm_deg"]) + abs(disc["ms_db"] - cont["ms_db"]))
    assert errs[1] < 0.15 * errs[0]  # about first order in dt
    assert errs[1] < 0.2


def test_the_continuous_ladrc_roll_loop_is_the_papers_roll_block(paper, every_loop):
    block = roll_margins(paper.vehicle, paper.controller.ladrc.phi, paper.controller.pd.kp,
                         paper.controller.pd.kd, paper.dt_s, motor_tau_s=0.005)
    for old, new in (("bare", "bare"), ("sample_delay", "delay"),
                     ("delay_and_motor_lag", "delay_motor")):
        f, g = block["ladrc"][old], every_loop["roll"]["ladrc"]["continuous"][new]
        assert g["gm_db"] == pytest.approx(f["gain_margin_db"], abs=1e-6)
        assert g["pm_deg"] == pytest.approx(f["phase_margin_deg"], abs=1e-6)
        assert g["ms_db"] == pytest.approx(f["sensitivity_peak_db"], abs=1e-3)


def test_every_loop_and_kind_respects_the_classical_bounds(every_loop):
    checked = 0
    for ch in CHANNELS:
        for kind in LINEAR_KINDS:
            for model in MODELS:
                for case in CASES:
                    f = every_loop[ch][kind][model][case]
                    assert set(f) == FIGURES
                    if not f["stable"]:
                        continue
                    where = (ch, kind, model, case)
                    # |1 + L| = |1 - 1/GM| at the phase crossover: Ms >= GM / |GM - 1|.
                    assert f["ms_db"] >= f["ms_bound_db"] - 1e-6, where
                    pm, ms = math.radians(f["pm_deg"]), 10 ** (f["ms_db"] / 20)
                    assert pm >= 2 * math.asin(min(1.0, 1 / (2 * ms))) - 1e-6, where
                    # the disk's gains and phases are guaranteed together: no more than
                    # either classical margin allows alone.
                    assert f["dgm_db"] <= abs(f["gm_db"]) + 1e-6, where
                    assert f["dpm_deg"] <= f["pm_deg"] + 1e-6, where
                    assert 0 < f["dm"] <= 2.0 + 1e-6, where
                    checked += 1
    assert checked >= 90


def test_the_crossovers_are_where_python_control_says(every_loop, paper):
    # |L(j wgc)| = 1 at the gain crossover (the discrete ones from interpolated data).
    loops = inner_loops(paper.controller, paper.vehicle, paper.dt_s, paper.dt_s, 0.005,
                        channels=("roll", "z"))
    for ch in ("roll", "z"):
        for kind in LINEAR_KINDS:
            for model in MODELS:
                f = every_loop[ch][kind][model]["delay"]
                lj = response(loops[ch][kind][model]["delay"].open,
                              np.array([f["w_gc_rad_s"]]))[0]
                assert abs(lj) == pytest.approx(1.0, abs=1e-3), (ch, kind, model)
                assert 180 + math.degrees(np.angle(lj)) == pytest.approx(f["pm_deg"],
                                                                         abs=0.05)


# The simulator's own kernels (cascade, allocation, mixer, RK4) against the discrete linear
# model, a small step from hover: they agree to 1e-6 of the step (the model leaves out only
# products of small quantities; measured: below 4e-10). adaptive_ladrc's altitude
# adaptation (gamma_z = 1/s) is the one part the model leaves out: 1e-4 there.
SIM_CASES = [(ch, kind) for ch in CHANNELS
             for kind in (*LINEAR_KINDS, "adaptive_ladrc", "scheduled_ladrc")]


@pytest.mark.parametrize(("channel", "kind"), SIM_CASES)
def test_the_discrete_model_steps_as_the_simulator_does(paper, channel, kind):
    step, duration = (0.05, 2.0) if channel == "z" else (0.05, 0.5)
    _, lin = linear_step(paper.controller, kind, channel, paper.vehicle, paper.dt_s, step,
                         duration)
    _, sim = simulated_step(paper.controller, kind, channel, paper.vehicle, paper.dt_s, step,
                            duration)
    tol = 1e-4 if (channel, kind) == ("z", "adaptive_ladrc") else 1e-6
    assert np.max(np.abs(lin - sim)) <= tol * step
    assert np.max(np.abs(sim)) > 0.3 * step  # (it did move)


@pytest.mark.slow  # the whole `swarm margins`, its 12 plots drawn (30 s)
def test_margins_json_is_strict_and_nested_channel_kind_model_case(tmp_path, capsys):
    assert cli.main(["margins", str(SCENARIO), "--json", "--out", str(tmp_path / "m"),
                     "--delay-ms", "2", "--motor-tau-ms", "5"]) == 0

    def refuse(constant: str) -> None:
        raise AssertionError(f"not strict JSON: {constant}")

    back = json.loads(capsys.readouterr().out, parse_constant=refuse)
    assert back["delay_s"] == pytest.approx(2e-3) and back["motor_tau_s"] == pytest.approx(5e-3)
    for ch in CHANNELS:
        assert set(back[ch]) == set(LINEAR_KINDS)
        for kind in LINEAR_KINDS:
            assert set(back[ch][kind]) == {"gains", *MODELS}
            for model in MODELS:
                assert set(back[ch][kind][model]) == set(CASES)
                for f in back[ch][kind][model].values():
                    assert set(f) == FIGURES
    assert set(back["same_as"]) == set(SAME_AS)
    assert back["roll"]["pd"]["continuous"]["bare"]["gm_db"] is None  # no phase crossover
    assert table(back["paper_roll"]) == table(roll_margins(
        Vehicle(), LadrcGains(30.0, 90.0), 15.0, 15.0, motor_tau_s=5e-3))
    res = inner_margins(load_scenario(SCENARIO).controller, Vehicle(), 1e-3, 2e-3, 5e-3)
    assert inner_table(back) == inner_table(res)
    run = tmp_path / "m"
    assert json.loads((run / "margins.json").read_text()) == back
    for name in ("bode", "nyquist", "gangof4"):
        for ch in CHANNELS:
            assert (run / "plots" / f"{name}_{ch}.png").stat().st_size > 10_000


def test_margins_refuses_a_negative_delay(capsys):
    assert cli.main(["margins", str(SCENARIO), "--no-plots", "--delay-ms", "-1"]) == 2
    assert "--delay-ms" in capsys.readouterr().err
