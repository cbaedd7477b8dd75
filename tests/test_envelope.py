"""The flight envelope: a drone that leaves it is named, the run stops, the data stays."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from swarm.engine.sim import simulate, simulate_batch
from swarm.model.envelope import BREACHES, Envelope, breach_kernel
from swarm.scenario import load_scenario, scenario_to_toml

ROOT = Path(__file__).resolve().parent.parent


def test_each_limit_has_its_reason():
    env = Envelope(tilt_max_deg=60.0, ground_z_m=0.0, speed_max_mps=10.0,
                   distance_max_m=100.0, rate_max_rad_s=5.0).packed
    ok = np.zeros(12)
    ok[2] = 1.0
    assert breach_kernel(ok, env) == 0
    cases = {1: (0, math.nan), 2: (7, math.radians(61.0)), 3: (2, -0.01), 4: (4, 10.5),
             5: (1, 100.5), 6: (10, 5.5)}
    for code, (k, value) in cases.items():
        x = ok.copy()
        x[k] = value
        assert breach_kernel(x, env) == code, BREACHES[code]
    assert breach_kernel(np.full(12, 0.5), Envelope().packed) == 0  # the defaults let fly


def _triangle(duration: float, sink: bool):
    """triangle_wind over a ground at -0.5 m; with ``sink`` its path lies 3 m below it."""
    s = load_scenario(ROOT / "scenarios" / "triangle_wind.toml")
    s = replace(s, duration_s=duration, envelope=Envelope(ground_z_m=-0.5))
    if sink:
        s = replace(s, trajectory=replace(s.trajectory, position_m=(0.0, 0.0, -3.0)))
    return s


def test_a_drone_that_hits_the_ground_stops_the_run_and_keeps_what_was_logged():
    s = _triangle(6.0, sink=True)
    r = simulate(s)
    assert r.crashes, "a drone told to fly below the ground hits it"
    c = r.crashes[0]
    assert c["reason"] == "it hit the ground" and c["drone_id"] in s.drone_ids
    assert 0.0 < c["t"] < s.duration_s
    logged = np.isfinite(r.logs.state[:, :, 0])
    t = r.logs.t
    assert logged[t < c["t"] - 0.02].all() and not logged[t > c["t"] + 0.05].any()
    assert "left the flight envelope" in r.crash_line()


def test_a_crash_in_a_batch_stops_its_own_scenario_only():
    good, bad = _triangle(3.0, sink=False), _triangle(3.0, sink=True)
    together = simulate_batch([good, bad])
    assert not together[0].crashes and together[1].crashes
    np.testing.assert_array_equal(together[0].logs.state, simulate(good).logs.state)
    np.testing.assert_array_equal(together[1].logs.state, simulate(bad).logs.state)


@pytest.mark.slow  # a `swarm run` subprocess
def test_swarm_run_names_the_drone_exits_non_zero_and_writes_the_data(tmp_path):
    s = _triangle(4.0, sink=True)
    path = tmp_path / "sink.toml"
    path.write_text(scenario_to_toml(s))
    out = tmp_path / "run"
    p = subprocess.run([sys.executable, "-m", "swarm.cli", "run", str(path), "--out", str(out),
                        "--no-plots"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert p.returncode == 3, p.stderr
    lines = [x for x in p.stderr.splitlines() if x.strip()]
    assert len(lines) == 1 and "left the flight envelope" in lines[0] and "drone" in lines[0]
    assert "Traceback" not in p.stderr
    text = (out / "metrics.json").read_text()
    assert "NaN" not in text
    json.loads(text)
    assert (out / "trajectory.npz").is_file()
