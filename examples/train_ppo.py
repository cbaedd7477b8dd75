"""Train one policy shared by every drone of ``formation_v0`` with Stable-Baselines3's
PPO, then score it beside the built-in cascade (the zero correction) on the same winds.

    pip install -e '.[train]'       # stable-baselines3 (and torch)
    python examples/train_ppo.py [--scenario FILE] [--timesteps 50000] [--out DIR]

The batched form (:mod:`swarm.env.vector`, ``--copies`` copies stepped as one engine
batch) is handed to PPO as a vector of its agents: one policy shared by every drone,
each drone of each copy an entry (:func:`shared_policy_vec_env`; SuperSuit's route
would do the same, but its vector no longer takes Stable-Baselines3 2.x's seeding).
Actions are ``"reference"`` corrections, so the policy learns what to add to the
consensus-LADRC references; PPO's policy starts near zero output, that is near the
built-in cascade. The model is saved in ``--out``; the script prints, per policy,
the mean formation error [m] and return over ``--episodes`` evaluation episodes (seeds
1000 onwards, unseen in training).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from swarm.env import formation_v0
from swarm.env.vector import FormationVectorEnv


def env_options(scenario: str | None, max_cycles: int) -> dict[str, Any]:
    """formation_v0's options for the scenario (None: its default) and episode length."""
    return {"max_cycles": max_cycles, **({} if scenario is None else {"scenario": scenario})}


def shared_policy_vec_env(venv: FormationVectorEnv) -> Any:
    """``venv``'s ``B x N`` agents as one Stable-Baselines3 ``VecEnv`` of ``B * N``
    entries (one policy for every drone). An agent that terminates ends its entry's
    episode; the entry then reads its last observation and reward 0 until the copies'
    episode ends, when every entry ends (truncated, for bootstrapping) and the copies
    reset at once, as SB3 expects."""
    from stable_baselines3.common.vec_env import VecEnv

    class SharedPolicy(VecEnv):
        def __init__(self) -> None:
            super().__init__(venv.num_envs * venv.num_agents, venv.single_observation_space,
                             venv.single_action_space)
            self._alive = np.ones(self.num_envs, dtype=bool)
            self._actions = np.zeros((self.num_envs, *venv.single_action_space.shape))

        def reset(self) -> np.ndarray:
            seed = self._seeds[0] if getattr(self, "_seeds", None) else None
            obs, _ = venv.reset(seed=seed)
            self._reset_seeds()
            self._alive[:] = True
            return obs.reshape(self.num_envs, -1)

        def step_async(self, actions: np.ndarray) -> None:
            self._actions = np.asarray(actions).reshape(self._actions.shape)

        def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict]]:
            obs, rew, term, trunc, info = venv.step(
                self._actions.reshape(venv.num_envs, venv.num_agents, -1))
            flat = obs.reshape(self.num_envs, -1)
            trunc = trunc.reshape(-1)
            over = bool(trunc.any()) or not info["alive"].any()
            done = np.ones(self.num_envs, bool) if over else term.reshape(-1) & self._alive
            infos: list[dict] = [{} for _ in range(self.num_envs)]
            for i in np.flatnonzero(done):
                infos[i] = {"terminal_observation": flat[i],
                            "TimeLimit.truncated": bool(trunc[i] or not self._alive[i])}
            self._alive &= ~done
            if over:
                flat = self.reset()
            return flat, rew.reshape(-1).astype(np.float32), done, infos

        def close(self) -> None:
            venv.close()

        def get_attr(self, name: str, indices: Any = None) -> list[Any]:
            return [getattr(venv, name)] * len(self._get_indices(indices))

        def set_attr(self, name: str, value: Any, indices: Any = None) -> None:
            setattr(venv, name, value)

        def env_method(self, name: str, *args: Any, indices: Any = None,
                       **kwargs: Any) -> list[Any]:
            return [getattr(venv, name)(*args, **kwargs)] * len(self._get_indices(indices))

        def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
            return [False] * len(self._get_indices(indices))

    return SharedPolicy()


def score(env: Any, act: Any, episodes: int) -> tuple[float, float]:
    """Mean formation error [m] over decisions and live agents, and mean return per
    agent, of ``act(observations) -> actions`` over ``episodes`` seeded episodes."""
    errors, returns = [], []
    for k in range(episodes):
        obs, _ = env.reset(seed=1000 + k)
        total = dict.fromkeys(env.agents, 0.0)
        while env.agents:
            obs, rew, _, _, info = env.step(act(obs))
            errors += [i["formation_error_m"] for i in info.values()]
            for a, r in rew.items():
                total[a] += r
        returns.append(np.mean(list(total.values())))
    return float(np.mean(errors)), float(np.mean(returns))


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default=None, help="a formation scenario (default "
                    "triangle_wind)")
    ap.add_argument("--timesteps", type=int, default=50_000, help="agent-steps to train")
    ap.add_argument("--max-cycles", type=int, default=250, help="decisions per episode")
    ap.add_argument("--copies", type=int, default=4, help="environments side by side")
    ap.add_argument("--episodes", type=int, default=5, help="evaluation episodes")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("runs/ppo_formation"))
    args = ap.parse_args(argv)

    from stable_baselines3 import PPO

    options = env_options(args.scenario, args.max_cycles)
    vec = shared_policy_vec_env(FormationVectorEnv(args.copies, **options))
    model = PPO("MlpPolicy", vec, n_steps=256, batch_size=256, learning_rate=3e-4,
                policy_kwargs={"log_std_init": -2.0}, seed=args.seed, verbose=0)
    model.learn(total_timesteps=args.timesteps, progress_bar=False)
    args.out.mkdir(parents=True, exist_ok=True)
    model.save(args.out / "model")
    vec.close()

    env = formation_v0.parallel_env(**options)
    zero = np.zeros(env.action_space(env.possible_agents[0]).shape, np.float32)

    def trained(obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        acts, _ = model.predict(np.stack(list(obs.values())), deterministic=True)
        return dict(zip(obs, acts, strict=True))

    print(f"{'policy':<28} {'formation error [m]':>20} {'return':>10}")
    for name, act in (("zero (consensus-LADRC)", lambda obs: dict.fromkeys(obs, zero)),
                      (f"PPO, {args.timesteps} agent-steps", trained)):
        err, ret = score(env, act, args.episodes)
        print(f"{name:<28} {err:>20.4f} {ret:>10.1f}")
    print(f"model: {args.out / 'model.zip'}")


if __name__ == "__main__":
    main()
