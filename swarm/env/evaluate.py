"""Scripted baselines as ``formation_v0`` policies, scored on the same seeded winds.

``python -m swarm.env.evaluate SCENARIO --policy zero|decentralised_pd --episodes 20
[--seed S] [--max-cycles K] [--json]`` flies ``--episodes`` episodes (seeds ``S .. S +
episodes - 1``, all in one batch: :mod:`swarm.env.vector`) and prints the mean and the
spread (standard deviation over episodes) of the formation error, the collisions and the
return.

- ``zero``: no correction in ``"reference"`` mode: the scenario's consensus cascade
  (consensus-LADRC for the shipped scenarios), exactly what ``swarm run`` flies.
- ``decentralised_pd``: no correction in ``"reference"`` mode, with the compensated-PD
  inner loops (``kind = "pd"``) and each drone flying its own slot on the plan
  (``coupling = "decentralised"``): the formation without consensus.

Per episode: ``formation_error_m`` is the mean over decisions and live agents of the
formation error (formation_v0's definition), ``collisions`` the agents that ended in a
collision, ``terminated`` those that ended for any reason, ``return`` the mean over
agents of the summed rewards.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from swarm.analysis.rundir import dumps
from swarm.env.kernels import R_COLLISION
from swarm.env.vector import FormationVectorEnv


@dataclass(frozen=True)
class Baseline:
    """A scripted policy: the env options it flies with, and its (constant) action."""

    options: dict[str, Any]
    doc: str

    def act(self, obs: np.ndarray, env: FormationVectorEnv) -> np.ndarray:
        """Actions ``(B, N, A)`` for observations ``(B, N, D)``: the neutral action."""
        return np.broadcast_to(env.core._neutral, (*obs.shape[:2], env.core._neutral.size))


POLICIES = {
    "zero": Baseline({}, "the scenario's consensus cascade, no correction"),
    "decentralised_pd": Baseline({"kind": "pd", "coupling": "decentralised"},
                                 "compensated PD, each drone on its own slot"),
}


def evaluate(scenario: str | Path, policy: str, episodes: int = 20, seed: int = 0,
             max_cycles: int | None = None) -> dict[str, Any]:
    """Score ``policy`` over ``episodes`` seeded episodes; returns the table's row."""
    if policy not in POLICIES:
        raise ValueError(f"policy: expected one of {sorted(POLICIES)}, got {policy!r}")
    base = POLICIES[policy]
    env = FormationVectorEnv(episodes, scenario, max_cycles=max_cycles, **base.options)
    obs, _ = env.reset(seed=seed)
    B, N = env.num_envs, env.num_agents
    err_sum, live_sum, ret = np.zeros(B), np.zeros(B), np.zeros((B, N))
    while True:
        alive = env.core.alive.copy()
        obs, rew, _, trunc, info = env.step(base.act(obs, env))
        ret += rew
        err_sum += np.where(alive, info["formation_error_m"], 0.0).sum(axis=1)
        live_sum += alive.sum(axis=1)
        if trunc.any() or not env.core.alive.any():
            break
    err = err_sum / np.maximum(live_sum, 1)
    collisions = (env.core.reason == R_COLLISION).sum(axis=1)
    ended = (~env.core.alive).sum(axis=1)
    per = ret.mean(axis=1)

    def stats(v: np.ndarray) -> dict[str, float]:
        return {"mean": float(np.mean(v)), "std": float(np.std(v))}

    return {"scenario": str(scenario), "policy": policy, "episodes": episodes,
            "seeds": [seed, seed + episodes - 1], "decisions": env.core.cycles,
            "formation_error_m": stats(err), "collisions": stats(collisions),
            "terminated": stats(ended), "return": stats(per)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m swarm.env.evaluate", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scenario")
    p.add_argument("--policy", choices=sorted(POLICIES), default="zero")
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-cycles", type=int, default=None)
    p.add_argument("--json", action="store_true", help="print the row as JSON")
    a = p.parse_args(argv)
    row = evaluate(a.scenario, a.policy, a.episodes, a.seed, a.max_cycles)
    if a.json:
        print(dumps(row))
        return 0
    print(f"{row['scenario']}  policy {row['policy']}  {row['episodes']} episodes "
          f"(seeds {row['seeds'][0]}..{row['seeds'][1]}), {row['decisions']} decisions")
    for key, unit in (("formation_error_m", "m"), ("collisions", ""), ("terminated", ""),
                      ("return", "")):
        st = row[key]
        print(f"  {key:<18} {st['mean']:10.4f} +- {st['std']:.4f} {unit}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
