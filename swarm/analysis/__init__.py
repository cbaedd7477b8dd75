"""What a run means: its run directory (:mod:`~swarm.analysis.rundir`), metrics and the
report (:mod:`~swarm.analysis.metrics`, :mod:`~swarm.analysis.report`,
:mod:`~swarm.analysis.plots`), the comparisons (:mod:`~swarm.analysis.compare`,
:mod:`~swarm.analysis.compare_kinds`, :mod:`~swarm.analysis.paper`), the loops'
margins (:mod:`~swarm.analysis.margins`), the cost of a control update
(:mod:`~swarm.analysis.timing`) and gain tuning (:mod:`~swarm.analysis.tune`)."""
