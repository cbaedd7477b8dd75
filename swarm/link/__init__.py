"""Drones in their own processes: the wire format (:mod:`~swarm.link.messages`), the bus
over Zenoh or in memory (:mod:`~swarm.link.transport`), the lock-step inbox
(:mod:`~swarm.link.lockstep`), one drone process's flags (:mod:`~swarm.link.agent_flags`),
the launcher that starts and watches them (:mod:`~swarm.link.launch`) and a pilot's
client (:mod:`~swarm.link.steer`). The only package that opens sockets."""
