"""Linear analysis of the inner loops at hover: the models
(:mod:`swarm.analysis.margins.model`), the roll loop against the paper's claims
(:mod:`swarm.analysis.margins.roll`), every loop and kind with disk margins
(:mod:`swarm.analysis.margins.inner`) and their plots (:mod:`swarm.analysis.margins.plots`)."""
