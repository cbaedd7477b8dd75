"""examples/: the training script and its Stable-Baselines3 vector (where the ``train``
extra is installed; the random rollout is README.md's, run by tests/test_readme.py)."""

from __future__ import annotations

import dataclasses
import importlib.util
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from swarm.env.vector import FormationVectorEnv
from swarm.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
SHORT = dataclasses.replace(load_scenario(ROOT / "scenarios" / "triangle_wind.toml"),
                            duration_s=2.0)


def _example():
    spec = importlib.util.spec_from_file_location("train_ppo", ROOT / "examples" /
                                                  "train_ppo.py")
    assert spec and spec.loader
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_shared_policy_vector_ends_entries_as_sb3_expects() -> None:
    """Two copies of three drones, two of copy 0 colliding at once: their entries end
    then (with their last observation), read zeros' reward after, and at the copies'
    truncation every entry ends and the copies reset in the same step."""
    pytest.importorskip("stable_baselines3")
    drones = list(SHORT.drones)
    drones[2] = dataclasses.replace(drones[2], initial_position_m=(4.7, 0.45, 0.0))
    collide = dataclasses.replace(SHORT, drones=tuple(drones))
    venv = FormationVectorEnv(2, scenario=collide, max_cycles=5)
    vec = _example().shared_policy_vec_env(venv)
    assert vec.num_envs == 6
    obs = vec.reset()
    assert obs.shape == (6, venv.single_observation_space.shape[0])
    zero = np.zeros((6, 3), np.float32)
    obs, rew, done, infos = vec.step(zero)
    assert done.tolist() == [False, True, True, False, True, True]  # both copies collide
    for i in np.flatnonzero(done):
        np.testing.assert_array_equal(infos[i]["terminal_observation"], obs[i])
        assert infos[i]["TimeLimit.truncated"] is False
    for _ in range(3):
        obs, rew, done, infos = vec.step(zero)
        assert not done.any() and rew[[1, 2, 4, 5]].tolist() == [0.0] * 4
    first = venv.core.seeds
    obs, rew, done, infos = vec.step(zero)  # the fifth decision: truncation
    assert done.all() and all(i["TimeLimit.truncated"] for i in infos)
    assert venv.core.cycles == 0 and venv.core.seeds == [q + 2 for q in first]
    assert np.isfinite(obs).all()


@pytest.mark.slow
def test_the_training_example_trains_and_scores(tmp_path: Path) -> None:
    pytest.importorskip("stable_baselines3")
    out = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "train_ppo.py"), "--timesteps", "600",
         "--max-cycles", "20", "--copies", "2", "--episodes", "1", "--out",
         str(tmp_path / "ppo")], capture_output=True, text=True, timeout=600, check=True)
    rows = [line for line in out.stdout.splitlines() if line.startswith(("zero", "PPO"))]
    assert len(rows) == 2
    for row in rows:
        err, ret = (float(v) for v in row.split()[-2:])
        assert 0.0 < err < 5.0 and np.isfinite(ret)
    assert (tmp_path / "ppo" / "model.zip").is_file()
