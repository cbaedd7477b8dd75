"""The flight controllers: the packed layout their kernels share
(:mod:`~swarm.control.layout`), the ``[controller]`` config and the built-in kinds' table
(:mod:`~swarm.control.config`), the kinds users register (:mod:`~swarm.control.kinds`),
one module per law (LADRC, compensated PD, adaptive and scheduled LADRC, SMC,
backstepping, MPC) and the cascade kernel that joins them
(:mod:`~swarm.control.cascade`)."""
