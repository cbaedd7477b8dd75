"""The command line, run as a user would: real processes, real files."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from swarm.analysis.rundir import read_run

ROOT = Path(__file__).resolve().parent.parent

pytestmark = pytest.mark.slow  # each test starts `python -m swarm.cli`


def swarm(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "swarm.cli", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=300, check=check)


def test_run_writes_a_complete_run_directory(tmp_path):
    out = tmp_path / "run"
    swarm("run", "scenarios/paper_step.toml", "--out", str(out))
    for name in ("scenario.toml", "manifest.json", "trajectory.npz", "metrics.json",
                 "events.jsonl", "plots/positions.png", "plots/angles.png",
                 "plots/rotor_speeds.png", "plots/errors.png"):
        assert (out / name).is_file(), name
    run = read_run(out)
    a = run.arrays
    t_len = len(a["t"])
    assert a["state"].shape == (t_len, 1, 12) and a["reference"].shape == (t_len, 1, 3)
    assert a["rotor_speed"].shape == (t_len, 1, 4) and a["wind"].shape == (t_len, 1, 3)
    assert a["disturbance_estimate"].shape == (t_len, 1, 4)
    assert list(a["drone_ids"]) == [0]
    assert np.allclose(np.diff(a["t"]), 1e-3)
    assert run.manifest["seed"] == 0 and run.manifest["controller"] == "ladrc"
    assert "numpy" in run.manifest["versions"]
    assert run.metrics["step"]["settling_s.z"] > 0
    # The scenario as run loads back to the same thing.
    again = swarm("run", str(out / "scenario.toml"), "--out", str(tmp_path / "again"),
                  "--no-plots")
    assert "run directory" in again.stdout
    np.testing.assert_array_equal(read_run(tmp_path / "again").arrays["state"], a["state"])


def strict_json(text: str) -> object:
    """``text`` parsed as RFC 8259 JSON: ``NaN`` or ``Infinity`` anywhere fails."""
    def refuse(constant: str) -> None:
        raise AssertionError(f"not strict JSON: {constant}")
    return json.loads(text, parse_constant=refuse)


def test_margins_json_is_strict_and_says_null_for_no_crossover():
    res = strict_json(swarm("margins", "--json", "--no-plots").stdout)
    assert res  # (the PD loop's bare gain margin is infinite: null, not Infinity)
    assert "null" in swarm("margins", "--json", "--no-plots").stdout


def test_paper_json_has_both_controllers_the_paper_and_every_reading():
    res = strict_json(swarm("paper", "--json").stdout)
    for ctrl in ("ladrc", "pd"):
        for key in ("settling_s.x", "settling_s.y", "settling_s.z", "disturbance_rms_m"):
            # Strict JSON: a signal that never settles has null, not NaN.
            assert isinstance(res[ctrl][key], float) or (ctrl, key) == ("pd", "settling_s.y")
            assert key in res["paper"][ctrl]
    assert res["pd"]["settling_s.y"] is None  # (the README's "not settled")
    assert set(res["readings"]) == {"acceleration/t", "acceleration/t-5", "force/t",
                                    "force/t-5"}
    # The force reading divides d by m = 0.2 kg: 5x the push, so a larger error.
    r = res["readings"]
    assert r["force/t"]["ladrc"]["disturbance_rms_m"] > r["acceleration/t"]["ladrc"][
        "disturbance_rms_m"]


def test_paper_table_prints_ours_beside_the_papers():
    out = swarm("paper").stdout
    assert "LADRC ours" in out and "paper" in out and "force/t-5" in out


def test_a_bad_scenario_is_a_clear_error(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\nduration_s = 1.0\n[[drone]]\nid = 0\nspeed = 3\n')
    p = swarm("run", str(bad), check=False)
    assert p.returncode == 2
    assert f"{bad}: drone[0].speed: unknown key" in p.stderr
    assert "Traceback" not in p.stderr


def test_replay_of_something_that_is_not_a_run_is_a_clear_error(tmp_path):
    p = swarm("replay", str(tmp_path), "--port", "0", check=False)
    assert p.returncode == 2
    assert "no trajectory.npz" in p.stderr and "Traceback" not in p.stderr


def test_an_unknown_controller_or_module_is_a_clear_error(tmp_path):
    r = swarm("run", "scenarios/paper_step.toml", "--controller", "lqr", check=False)
    assert r.returncode == 2 and "--controller: kind: expected one of 'ladrc'" in r.stderr
    r = swarm("run", "scenarios/paper_step.toml", "--controller-module",
              str(tmp_path / "none.py"), check=False)
    assert r.returncode == 2 and "none.py: no such controller module" in r.stderr
    bad = tmp_path / "bad.py"
    bad.write_text("raise ImportError('no gains here')\n")
    r = swarm("compare", "scenarios/paper_step.toml", "--controllers", "ladrc",
              "--controller-module", str(bad), check=False)
    assert r.returncode == 2 and "bad.py: ImportError: no gains here" in r.stderr


def test_compare_controllers_is_the_papers_table_5_as_strict_json(tmp_path):
    text = (ROOT / "scenarios" / "paper_step.toml").read_text().replace(
        "duration_s = 20.0", "duration_s = 8.0")
    path = tmp_path / "step.toml"
    path.write_text(text)
    r = swarm("compare", str(path), "--controllers", "ladrc,pd", "--json", "--out",
              str(tmp_path / "cmp"), "--no-plots")
    report = json.loads(r.stdout)  # (json.loads accepts NaN: check there is none)
    assert "NaN" not in r.stdout and "Infinity" not in r.stdout
    assert report["kinds"] == ["ladrc", "pd"] and report["paper"]["pd"]["complexity"] == "Low"
    for k in ("ladrc", "pd"):
        row = report[k]
        assert row["robust_crashes"] == 0
        assert row["settling_s"] is None or 0 < row["settling_s"] < 5  # (before d(t))
        assert 0 <= row["chattering"] <= 1 and row["update_us"] > 0
        assert row["rejection_rms_m"] <= row["robust_worst_rejection_rms_m"] + 1e-12
        assert (tmp_path / "cmp" / k / "trajectory.npz").exists()
    assert 0 < report["ladrc"]["settling_s"] < 5
    assert json.loads((tmp_path / "cmp" / "compare.json").read_text()) == report
