"""Experiment: does feeding forward the upwind neighbours' disturbance estimates help?

    python bench/disturbance_sharing.py

Issue 3 asks for "disturbance sharing (an option, off by default): followers feed
forward what their upwind neighbours met; measure whether it helps; keep it only if it
does". This script measures it before anything is built into the wire format: on the
in-process engine (consensus-LADRC with the position observer, whose x/y estimates and
the altitude LESO's are the disturbances a neighbour could share), each follower adds
``-g (mean of its upwind in-neighbours' estimates - its own)`` as an acceleration
feed-forward at every exchange, for a few gains ``g``. Upwind: the neighbour sits
against the wind (or the gust front) as seen from the follower. It prints formation
error with and without, per scenario. The verdict and the numbers are in the README.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from swarm.analysis.report import formation_errors
from swarm.control.layout import S_POS_OBS
from swarm.engine.sim import DroneSet, fly
from swarm.formation.references import References
from swarm.scenario import Scenario, load_scenario

ROOT = Path(__file__).resolve().parent.parent


def wind_direction(s: Scenario) -> np.ndarray:
    """Unit vector the air moves toward: the mean wind's, else the first gust's front."""
    deg = s.wind.direction_deg if s.wind.mean_speed_mps > 0 or not s.wind.gusts else \
        s.wind.gusts[0].heading_deg
    return np.array([np.cos(np.radians(deg)), np.sin(np.radians(deg)), 0.0])


def run(s: Scenario, gain: float) -> tuple[float, float]:
    """(RMS, max) formation error of the followers after take-off [m], under the ``pv``
    law it was measured with (whose reference has room for an acceleration feed-forward)."""
    s = replace(s, formation=replace(s.formation, law="pv"))
    drones, refs = DroneSet([s]), References(s)
    g, u = refs.graph, wind_direction(s)

    def share(step: int, mode: np.ndarray, base: np.ndarray) -> None:
        pos, c = drones.x[:, 0:3], drones.c
        est = np.stack([c[:, S_POS_OBS + 2], c[:, S_POS_OBS + 5], c[:, 2]], axis=1)
        for i in g.followers():
            heard = list(np.flatnonzero(g.adjacency[i]))
            if g.pinning[i]:
                heard.append(g.leader)
            up = [j for j in heard if np.dot(pos[j] - pos[i], u) < 0]
            if up:
                base[i, 6:9] = -gain * (est[up].mean(axis=0) - est[i])

    fly(drones, [refs], share if gain else None)
    lg, lead = drones.logs, s.leader_index
    column = np.full(lg.t.shape[0], lead)  # (no drone is lost here)
    fe = np.delete(formation_errors(s, lg.t, lg.state[:, :, 0:3], column), lead, axis=1)
    keep = lg.t >= s.trajectory.start_s
    return float(np.sqrt(np.mean(fe[keep] ** 2))), float(fe[keep].max())


def main() -> None:
    gains = (0.0, 0.5, 1.0)
    print(f"{'scenario':16} " + " ".join(f"{'g=' + str(g) + ' RMS/max [m]':>22}" for g in gains))
    for name in ("triangle_wind", "gust_only", "v7_lemniscate"):
        s = load_scenario(ROOT / "scenarios" / f"{name}.toml")
        cells = [run(s, g) for g in gains]
        print(f"{name:16} " + " ".join(f"{r:>12.4f} / {m:<7.4f}" for r, m in cells), flush=True)


if __name__ == "__main__":
    main()
