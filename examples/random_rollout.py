from swarm.env import formation_v0
env = formation_v0.parallel_env(max_cycles=200)
observations, infos = env.reset(seed=1)
while env.agents:
    observations, rewards, terminations, truncations, infos = env.step({a: env.action_space(a).sample() for a in env.agents})
