"""swarm compare on a short formation run: every controller, one wind."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from swarm.analysis.compare import settle_after
from swarm.engine.sim import simulate
from swarm.scenario import load_scenario, scenario_to_toml

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.slow  # a `swarm compare` subprocess
def test_compare_json_and_run_directory(tmp_path):
    s = load_scenario(ROOT / "scenarios" / "gust_only.toml")
    path = tmp_path / "g.toml"
    path.write_text(scenario_to_toml(replace(s, duration_s=16.0)))
    out = tmp_path / "cmp"
    p = subprocess.run([sys.executable, "-m", "swarm.cli", "compare", str(path), "--json",
                        "--out", str(out)], cwd=ROOT, capture_output=True, text=True,
                       timeout=300, check=True)
    res = json.loads(p.stdout)
    for name in ("consensus_ladrc", "decentralised_pd"):
        assert res[name]["rms_formation_error_m"] > 0
        assert res[name]["max_formation_error_m"] >= res[name]["rms_formation_error_m"]
        assert res["paper"][name]["max_formation_error_m"] in (0.2, 0.5)
        assert (out / name / "trajectory.npz").is_file()
    for png in ("formation_error.png", "tracks.png", "wind.png"):
        assert (out / png).is_file()
    assert 0.5 < res["wind_push_mps2"]["peak"] < 5.0
    # The same wind: both runs saw the same air at the first (identical) sample.
    a = np.load(out / "consensus_ladrc" / "trajectory.npz")["wind"]
    b = np.load(out / "decentralised_pd" / "trajectory.npz")["wind"]
    np.testing.assert_array_equal(a[0], b[0])


def test_settle_after_measures_the_return_to_the_pre_event_level():
    t = np.arange(0.0, 20.0, 0.01)
    e = np.full_like(t, 0.02)
    bump = (t >= 10.0) & (t < 12.5)
    e[bump] = 0.5
    assert abs(settle_after(t, e, 10.0) - 2.5) < 0.02
    assert np.isnan(settle_after(t, np.where(t >= 10, 1.0, 0.0), 10.0))


def test_a_batch_of_scenarios_equals_each_run_alone():
    from swarm.engine.sim import simulate_batch

    s = replace(load_scenario(ROOT / "scenarios" / "triangle_wind.toml"), duration_s=4.0)
    batch = [replace(s, seed=k) for k in (1, 2, 3)]
    together = simulate_batch(batch)
    for sc, r in zip(batch, together, strict=True):
        np.testing.assert_array_equal(r.logs.state, simulate(sc).logs.state)
    assert not np.array_equal(together[0].logs.wind, together[1].logs.wind)  # other seeds
