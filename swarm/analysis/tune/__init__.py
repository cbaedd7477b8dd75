"""``swarm tune``: Monte Carlo tuning of one LADRC channel's ``omega_o, omega_c`` (the
paper's Table 4), on every core or on a Dask cluster.

Layout: :mod:`~swarm.analysis.tune.trials` (what a trial is, its random errors, its metrics),
:mod:`~swarm.analysis.tune.executors` (local worker processes or Dask; results in grid order),
:mod:`~swarm.analysis.tune.sweep` (the grid, the score, the guideline, held-out and robustness),
:mod:`~swarm.analysis.tune.report` (heat maps, ``tune.json``, the table).
"""

from swarm.analysis.tune.executors import DASK_EXTRA, EXECUTORS, ExecutorError, default_workers
from swarm.analysis.tune.sweep import PAPER_TABLE4, parse_grid, tune
from swarm.analysis.tune.trials import CHANNELS, DISTRIBUTIONS, Errors, trial_scenario

__all__ = ["CHANNELS", "DASK_EXTRA", "DISTRIBUTIONS", "EXECUTORS", "PAPER_TABLE4", "Errors",
           "ExecutorError", "default_workers", "parse_grid", "trial_scenario", "tune"]
