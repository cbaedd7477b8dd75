"""What a run did over a window of simulated time: each drone's formation error then,
and the link summaries its drone process recorded, for a network fault (a partition,
a burst of delay) that the run itself did not know of.

The window is the caller's: whoever made the fault knows when it was (the namespace
tests set a link down; ``docs/net_delay_table.py`` delays every link for the whole
flight). The errors are those of the run's metrics (:func:`swarm.analysis.report.
formation_errors`: from each drone's slot relative to the current leader's actual
position), over the logged samples with ``t0_s <= t < t1_s``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from swarm.analysis import rundir
from swarm.analysis.report import formation_errors


class WindowError(NamedTuple):
    """One drone's formation error over a window."""

    rms_m: float | None  # root mean square over its samples [m]; None: no sample
    max_m: float | None  # the largest [m]
    samples: int  # logged samples in the window with a state


def formation_error_between(run: rundir.RunData, t0_s: float, t1_s: float
                            ) -> dict[int, WindowError]:
    """Each drone's formation error over ``t0_s <= t < t1_s`` [s] of simulated time,
    by drone id (the leader's is zero)."""
    s = rundir.flown_scenario(run.path)
    t = run.arrays["t"]
    pos = run.arrays["state"][..., 0:3]
    err = formation_errors(s, t, pos, rundir.leaders_of(run, s),
                           losses=rundir.losses_of(s, run.events))
    keep = (t >= t0_s) & (t < t1_s)
    out = {}
    for j, i in enumerate(s.drone_ids):
        e = err[keep, j]
        e = e[np.isfinite(e)]
        out[i] = (WindowError(float(np.sqrt(np.mean(e**2))), float(e.max()), int(e.size))
                  if e.size else WindowError(None, None, 0))
    return out


def outage_summary(run: rundir.RunData, t0_s: float, t1_s: float) -> dict[str, object]:
    """A window's record, as JSON: the window [s], each drone's formation error in it
    (rms and max [m]), and each drone's link summaries from its ``done.json`` (the
    manifest's ``drones``): the staleness of the states it flew on and their delay,
    median, p99 and max [s] over the whole run, its stale states and deadline misses."""
    errors = formation_error_between(run, t0_s, t1_s)
    drones = run.manifest.get("drones", {})
    per = {}
    for i, e in errors.items():
        d = drones.get(str(i))
        d = d if isinstance(d, dict) else {}
        per[str(i)] = {"formation_error_rms_m": e.rms_m, "formation_error_max_m": e.max_m,
                       "samples": e.samples, "staleness_s": d.get("staleness_s"),
                       "message_delay_s": d.get("message_delay_s"),
                       "stale_neighbour_states": d.get("stale_neighbour_states"),
                       "deadline_misses": d.get("deadline_misses")}
    return {"window_s": [t0_s, t1_s], "drones": per}
