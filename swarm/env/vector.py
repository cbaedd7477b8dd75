"""A batch of ``B`` copies of ``formation_v0`` stepped as one engine batch, for training.

Gymnasium-style, with the agent axis kept: ``reset(seed)`` returns ``obs (B, N, D)``
float32 and ``step(actions (B, N, A))`` returns ``obs, rewards (B, N), terminations
(B, N), truncations (B, N), infos`` (``infos`` holds the reward's parts and ``alive``,
each ``(B, N)``). Copy ``b`` flies the wind of seed ``seed + b``. The layouts are those
of :mod:`swarm.env.formation_v0` (the same core computes both).

The copies share one clock (the engine steps them together, and the wind and the plan
are functions of time): an episode ends for all of them at ``max_cycles``, or once
every agent of every copy has terminated. A terminated agent's rows stay in the arrays
until then: its observation is its last one, its reward 0, its ``alive`` False and its
``terminations`` True from the decision it ended. The step after an episode's end resets
every copy (with the next seeds, ``seed + B``, ...) and returns the first observations,
with zero rewards and no termination: Gymnasium's next-step autoreset.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces

from swarm.env.core import FormationCore
from swarm.env.formation_v0 import config_of, scenario_of
from swarm.scenario import Scenario


class FormationVectorEnv:
    """``num_envs`` copies of ``formation_v0`` (options as ``formation_v0``'s)."""

    metadata: ClassVar[dict[str, Any]] = {"name": "formation_v0_vector",
                                          "autoreset_mode": "next_step"}

    def __init__(self, num_envs: int, scenario: str | Path | Scenario | None = None,
                 **options: Any) -> None:
        self.core = FormationCore(scenario_of(scenario), num_envs, config_of(options))
        self.num_envs, self.num_agents = self.core.B, self.core.N
        self.agents = list(self.core.agents)
        self.single_observation_space = self.core.observation_space
        self.single_action_space = self.core.action_space
        self.single_state_space = self.core.state_space
        shape = (self.num_envs, self.num_agents)
        o, a = self.core.observation_space, self.core.action_space
        self.observation_space = spaces.Box(np.broadcast_to(o.low, (*shape, *o.shape)),
                                            np.broadcast_to(o.high, (*shape, *o.shape)),
                                            dtype=np.float32)
        self.action_space = spaces.Box(np.broadcast_to(a.low, (*shape, *a.shape)),
                                       np.broadcast_to(a.high, (*shape, *a.shape)),
                                       dtype=np.float32)
        self.max_cycles = self.core.max_cycles
        self.render_mode = None  # (no rendering of the batch: formation_v0 renders one)
        self._seed = self.core.scenario.seed
        self._done = False
        self._last: np.ndarray | None = None

    def reset(self, seed: int | None = None, options: dict | None = None,
              ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        if seed is not None:
            self._seed = int(seed)
        else:
            self._seed += self.num_envs
        obs = self.core.reset([self._seed + b for b in range(self.num_envs)])
        self._done, self._last = False, obs
        return obs, {"alive": self.core.alive.copy()}

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                  np.ndarray, dict[str, np.ndarray]]:
        shape = (self.num_envs, self.num_agents)
        if self._done:
            obs, info = self.reset()
            return obs, np.zeros(shape), np.zeros(shape, bool), np.zeros(shape, bool), info
        was = self.core.alive.copy()
        out = self.core.step(actions)
        assert self._last is not None
        obs = np.where(was[..., None], out["obs"], self._last)
        self._last = obs
        terminated = ~self.core.alive
        truncated = np.full(shape, bool(out["truncated"])) & self.core.alive
        self._done = bool(out["truncated"]) or not self.core.alive.any()
        info = {k: out[k] for k in ("formation_error_m", "separation_penalty", "effort",
                                    "reward_own", "reward_shared", "closest_m",
                                    "filtered")}
        info["alive"] = self.core.alive.copy()
        return obs, out["reward"], terminated, truncated, info

    def state(self) -> np.ndarray:
        """``(B, S)`` each copy's state (see formation_v0)."""
        return self.core.state()

    def close(self) -> None:
        pass
