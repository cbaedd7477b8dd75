"""Multi-agent environments over the in-process engine: :mod:`swarm.env.formation_v0`
(PettingZoo) and :mod:`swarm.env.vector` (a batch of copies for training)."""
