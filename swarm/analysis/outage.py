"""What a run did over a window of simulated time: each drone's formation error then,
and the link summaries its drone process recorded, for a network fault (a partition,
a burst of delay).

The window is the caller's (whoever made the fault knows when it was: the namespace
tests set a link down; ``docs/net_delay_table.py`` delays every link for the whole
flight), or a drone's own: in real time a drone logs an ``outage`` event for each spell
in which it flew on none of its talkers' states (each older than
``formation.staleness_s``, or none heard), and :func:`outages` gives the manifest's
record of them. The errors are those of the run's metrics
(:func:`swarm.analysis.report.formation_errors`: from each drone's slot relative to the
current leader's actual position), over the logged samples with ``t0_s <= t < t1_s``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from swarm.analysis import rundir
from swarm.analysis.report import formation_errors
from swarm.engine.sim import RunResult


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
    err = formation_errors(s, t, run.arrays["state"][..., 0:3], rundir.leaders_of(run, s),
                           losses=rundir.losses_of(s, run.events))
    return _window(s.drone_ids, t, err, t0_s, t1_s)


def _window(ids: tuple[int, ...], t: np.ndarray, err: np.ndarray, t0_s: float, t1_s: float,
            ) -> dict[int, WindowError]:
    keep = (t >= t0_s) & (t < t1_s)
    out = {}
    for j, i in enumerate(ids):
        e = err[keep, j]
        e = e[np.isfinite(e)]
        out[i] = (WindowError(float(np.sqrt(np.mean(e**2))), float(e.max()), int(e.size))
                  if e.size else WindowError(None, None, 0))
    return out


def outages(result: RunResult, events: list[dict]) -> list[dict]:
    """The outages the drones logged (their ``outage`` events), as the manifest keeps
    them: who (``drone_id``), from when to when it flew on no talker's state
    (``t0_s``, ``t1_s``, simulated [s]), how old the newest state it had grew at worst
    (``newest_state_age_max_s``) and every drone's formation error over the spell
    (``formation_error_m``: rms and max by drone id [m]; None where it has no sample)."""
    spells = [e for e in events if e.get("kind") == "outage" and e.get("t") is not None
              and e.get("t_end") is not None]
    if not spells:
        return []
    s, lg = result.scenario, result.logs
    err = formation_errors(s, lg.t, lg.state[..., 0:3], result.leader, losses=result.losses)
    out = []
    for e in sorted(spells, key=lambda e: (e["t"], e["drone_id"])):
        errors = _window(s.drone_ids, lg.t, err, float(e["t"]), float(e["t_end"]))
        out.append({"drone_id": e["drone_id"], "t0_s": e["t"], "t1_s": e["t_end"],
                    "newest_state_age_max_s": e.get("age_max_s"),
                    "formation_error_m": {str(i): {"rms": w.rms_m, "max": w.max_m}
                                          for i, w in errors.items()}})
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
