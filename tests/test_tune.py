"""``swarm tune``: the sweep end to end, common random numbers, worker-count and Dask
independence (bit for bit), the batch invariant on trials, strict JSON."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from swarm.analysis.rundir import dumps
from swarm.analysis.tune import Errors, parse_grid, trial_scenario, tune
from swarm.analysis.tune.sweep import evaluate
from swarm.analysis.tune.trials import metrics_of, with_trial
from swarm.cli import main
from swarm.engine.sim import simulate_batch
from swarm.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "scenarios" / "paper_step.toml"
WO, WC = np.array([60.0, 120.0]), np.array([15.0, 45.0])
SMALL = {"trials": 3, "seed": 7, "duration_s": 1.0, "batch": 4, "quiet": True}


@pytest.fixture(scope="module")
def base():
    return load_scenario(PAPER)


@pytest.fixture(scope="module")
def local(base):
    return tune(base, "roll", WO, WC, workers=1, robustness=True, **SMALL)


def test_grid_parsing():
    np.testing.assert_allclose(parse_grid("60:120:13"), np.arange(60, 121, 5))
    assert parse_grid("90").tolist() == [90.0]
    with pytest.raises(ValueError, match=r"--wc: expected lo:hi:n"):
        parse_grid("15:45", "--wc")
    with pytest.raises(ValueError, match=r"--wo: need 0 < lo <= hi"):
        parse_grid("120:60:3")


def test_cli_end_to_end_writes_its_files(tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(["tune", str(PAPER), "--channel", "roll", "--wo", "60:120:2", "--wc",
               "15:45:2", "--trials", "2", "--duration", "1", "--workers", "1", "--out",
               str(out), "--robustness"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "Table 4 (roll)" in text and "paper" in text and "held out" in text
    assert "robustness of" in text
    for name in ("tune.json", "trial.toml", *(f"plots/{n}.png" for n in (
            "settling_time", "overshoot", "control_effort", "failure_rate", "phase_margin"))):
        assert (out / name).stat().st_size > 0, name
    res = json.loads((out / "tune.json").read_text())
    assert np.array(res["maps"]["settling_mean_s"]).shape == (2, 2)
    assert load_scenario(out / "trial.toml").duration_s == 1.0  # (runnable: swarm run)


def test_tune_json_is_strict(local, tmp_path, capsys):
    text = dumps(local)
    json.loads(text, parse_constant=lambda c: pytest.fail(f"non-strict JSON: {c}"))
    rc = main(["tune", str(PAPER), "--wo", "60:120:2", "--wc", "15:45:2", "--trials", "1",
               "--duration", "1", "--workers", "1", "--out", str(tmp_path / "j"), "--json"])
    assert rc == 0
    json.loads(capsys.readouterr().out,
               parse_constant=lambda c: pytest.fail(f"non-strict JSON: {c}"))


def test_common_random_numbers(base):
    """Every grid point flies the same draws: the draws depend on the seed only, and a
    point's trials are the same whatever grid it sits in."""
    a = Errors.draw(3, np.random.SeedSequence(7).spawn(2)[0])
    b = Errors.draw(3, np.random.SeedSequence(7).spawn(2)[0])
    np.testing.assert_array_equal(a.array, b.array)
    trial = trial_scenario(base, "roll", 1.0)
    pts = np.array([[60.0, 15.0], [120.0, 45.0]])
    both = evaluate(trial, "roll", pts, a, 1, "local", None, 4, "t", True)
    alone = evaluate(trial, "roll", pts[1:], a, 1, "local", None, 4, "t", True)
    np.testing.assert_array_equal(both[1], alone[0])
    # ... and each trial k of each point was built from draw k.
    s0 = [with_trial(trial, "roll", *p, a.array[k]) for p in pts for k in range(3)]
    assert [s.seed for s in s0[:3]] == [s.seed for s in s0[3:]] == a.wind_seed.tolist()
    assert [s.plant.mass_scale for s in s0[:3]] == [s.plant.mass_scale for s in s0[3:]]


@pytest.mark.slow  # workers=2: a process pool
def test_result_does_not_depend_on_workers(base, local):
    two = tune(base, "roll", WO, WC, workers=2, robustness=True, **SMALL)
    for key in local["maps"]:
        np.testing.assert_array_equal(np.asarray(two["maps"][key]),
                                      np.asarray(local["maps"][key]), err_msg=key)
    for key in ("best", "guideline", "heldout", "robustness"):
        assert dumps(two[key]) == dumps(local[key]), key


def test_a_batch_of_trials_equals_each_alone(base):
    trial = trial_scenario(base, "roll", 1.0)
    draws = Errors.draw(3, np.random.SeedSequence(3)).array
    scenarios = [with_trial(trial, "roll", wo, wc, d)
                 for (wo, wc), d in zip([(60, 15), (90, 30), (120, 45)], draws, strict=True)]
    together = simulate_batch(scenarios)
    for s, r in zip(scenarios, together, strict=True):
        alone = simulate_batch([s])[0]
        np.testing.assert_array_equal(r.logs.state, alone.logs.state)
        np.testing.assert_array_equal(r.logs.inputs, alone.logs.inputs)
    np.testing.assert_array_equal(metrics_of(scenarios, "roll"),
                                  np.vstack([metrics_of([s], "roll") for s in scenarios]))


def test_the_nominal_roll_trial_settles_to_its_step(base):
    """The trial's target is the tilt limit: the nominal drone settles there, as fast as
    a double pole at -wc allows (5.83 / wc, 2 %) give or take the observer."""
    trial = trial_scenario(base, "roll", 1.0)
    nominal = np.array([1.0] * 9 + [0.0])
    m = metrics_of([with_trial(trial, "roll", 90.0, 30.0, nominal)], "roll")[0]
    assert m[3] == 0.0
    assert 5.83 / 30 - 0.02 <= m[0] <= 5.83 / 30 + 0.05
    assert m[1] < 5.0


def test_unknown_executor_and_missing_scheduler(base):
    from swarm.analysis.tune import ExecutorError

    with pytest.raises(ExecutorError, match=r"--scheduler"):
        pytest.importorskip("dask.distributed")
        tune(base, "roll", WO[:1], WC[:1], executor="dask", **SMALL)


@pytest.mark.slow  # a Dask LocalCluster of two worker processes
def test_dask_equals_local_bit_for_bit(base, local):
    distributed = pytest.importorskip(
        "distributed", reason="dask is not installed: pip install 'ladrc-swarm[dask]'")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        remote = tune(base, "roll", WO, WC, workers=1, executor="dask",
                      scheduler=cluster.scheduler_address, robustness=True, **SMALL)
    for key in local["maps"]:
        np.testing.assert_array_equal(np.asarray(remote["maps"][key]),
                                      np.asarray(local["maps"][key]), err_msg=key)
    for key in ("best", "guideline", "heldout", "robustness"):
        assert dumps(remote[key]) == dumps(local[key]), key
