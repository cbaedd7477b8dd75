"""The in-process simulator: the compiled loops that step drones tick by tick
(:mod:`~swarm.engine.loops`), the drone sets and runs around them
(:mod:`~swarm.engine.sim`, :func:`~swarm.engine.sim.simulate`) and the arrays a run logs
(:mod:`~swarm.engine.logs`)."""
