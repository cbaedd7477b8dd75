"""A new user: the wheel in a fresh virtual environment, an empty cache folder, a folder
that is not the clone, a busy machine; the quick start's launch and the README's
rollout must work with the default timeouts (``bench/first_run.py`` runs the same
steps and prints their times)."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

pytest.importorskip("build", reason="the wheel is built with 'build' (the test extra)")
_spec = importlib.util.spec_from_file_location("first_run", ROOT / "bench" / "first_run.py")
assert _spec is not None and _spec.loader is not None
first_run = sys.modules["first_run"] = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(first_run)  # (bench/ is no package: the script, imported)

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def install(tmp_path_factory):
    if not (ROOT / ".git").exists():
        pytest.skip("needs a git checkout (the wheel is built from the tracked files)")
    return first_run.fresh_install(tmp_path_factory.mktemp("new-user"))


def test_the_wheel_is_what_runs_and_it_carries_the_scenarios(install, tmp_path):
    env = first_run.user_env(tmp_path / "cache")
    where = subprocess.run([str(install.python), "-c",
                            "import swarm, swarm.scenario as s; print(swarm.__file__); "
                            "print(s.shipped_folder())"],
                           cwd=tmp_path, env=env, capture_output=True, text=True, check=True)
    package, shipped = where.stdout.split()
    venv = install.bin.parent
    assert Path(package).is_relative_to(venv), package  # not the clone
    assert Path(shipped).is_relative_to(venv)
    listed = subprocess.run([str(install.swarm), "scenarios"], cwd=tmp_path, env=env,
                            capture_output=True, text=True, check=True).stdout
    names = sorted(p.stem for p in (ROOT / "scenarios").glob("*.toml"))
    assert [line.split()[0] for line in listed.splitlines()[:-1]] == names
    wrong = subprocess.run([str(install.swarm), "run", "no_such_scenario"], cwd=tmp_path,
                           env=env, capture_output=True, text=True)
    assert wrong.returncode == 2
    assert len(wrong.stderr.strip().splitlines()) == 1
    assert all(n in wrong.stderr for n in names)


def test_a_cold_first_launch_beside_a_busy_core_completes_with_the_defaults(install, tmp_path):
    r = first_run.first_launch(install, tmp_path / "user", tmp_path / "cache", busy=True)
    assert r["rc"] == 0, r["output"][-3000:]
    assert r["status"] == "completed", r["output"][-3000:]
    assert "compiling the flight kernels" in r["output"]  # the cache was cold: it said so
    assert r["kernels_s"] > 0 and r["startup_s"] > 0
    assert not (tmp_path / "user" / "runs").exists()  # (--out was given: nothing else)
    again = first_run.first_launch(install, tmp_path / "user2", tmp_path / "cache")
    assert again["status"] == "completed"
    assert "compiling" not in again["output"]  # warm: nothing to say
    a = json.loads((tmp_path / "user" / "run" / "metrics.json").read_text())
    b = json.loads((tmp_path / "user2" / "run" / "metrics.json").read_text())
    assert a["swarm"] == b["swarm"]  # lock-step: the same run, cold or warm


def test_the_readme_rollout_runs_from_another_folder(install, tmp_path):
    rollout = (ROOT / "examples" / "random_rollout.py").read_text()
    (tmp_path / "rollout.py").write_text(rollout)
    done = subprocess.run([str(install.python), "rollout.py"], cwd=tmp_path,
                          env=first_run.user_env(tmp_path / "cache"), capture_output=True,
                          text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
