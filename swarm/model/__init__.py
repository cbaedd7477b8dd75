"""The world a drone flies in: the quadrotor's Newton-Euler model
(:mod:`~swarm.model.dynamics`), the flight envelope that says when it has crashed or
diverged (:mod:`~swarm.model.envelope`) and the wind field every process shares
(:mod:`~swarm.model.wind`). Nothing here knows of controllers, formations or processes."""
