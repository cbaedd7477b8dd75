"""From a plan and the neighbours' states to each drone's reference: the leader's path
(:mod:`~swarm.formation.trajectory`), its detours off it (:mod:`~swarm.formation.detour`)
and a pilot's steering (:mod:`~swarm.formation.steering`), each drone's slot
(:mod:`~swarm.formation.slots`), the graph and its weights
(:mod:`~swarm.formation.consensus`) and the reference kernels that join them
(:mod:`~swarm.formation.references`). Pure functions on arrays; no transport."""
