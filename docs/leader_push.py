"""How far the leader is pushed against what consensus buys: the README's table,
generated.

    python docs/leader_push.py           # print the table (Markdown)
    python docs/leader_push.py --write   # replace it in README.md

``leader_pushed`` flown with the push on its leader scaled from 1 to 4 times the paper's
``d(t)``. Per scale, how far the leader goes off the plan (its max tracking error under
consensus-LADRC) and each controller's RMS formation error (``swarm compare``'s
figures, from ``swarm.analysis.compare.compare``). While ``d`` asks for less than the tilt limit
allows (about 5.7 m/s^2), the leader's own LADRC takes the push back within decimetres,
and consensus-LADRC's error is more than half of decentralised LADRC's; past it, the
leader is carried metres off the plan, only consensus goes with it, and its error is
under 0.3 of the decentralised controllers'. ``tests/test_readme.py`` recomputes the
table and checks both.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import readme_blocks
from readme_blocks import cell

from swarm.analysis.compare import compare
from swarm.analysis.paper import disturbance_peak
from swarm.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = "leader_pushed"
SCALES = (1.0, 1.5, 2.0, 2.5, 3.0, 3.5)
CONTROLLERS = (("consensus_ladrc", "consensus-LADRC"),
               ("decentralised_ladrc", "decentralised LADRC"),
               ("consensus_pd", "consensus PD"), ("decentralised_pd", "decentralised PD"))
BLOCK = "leader-push"


def rows() -> list[dict]:
    """Per scale: ``scale``, d's ``peak_mps2``, the leader's ``departure_m`` from the
    plan and ``rms`` ``{controller: RMS formation error [m]}``."""
    s = load_scenario(ROOT / "scenarios" / f"{SCENARIO}.toml")
    out = []
    for scale in SCALES:
        pushed = replace(s, disturbance=replace(s.disturbance, scale=scale))
        rep = compare(pushed, None)
        leader = str(s.formation.leader)
        out.append({"scale": scale, "peak_mps2": disturbance_peak(pushed, pushed.disturbance),
                    "departure_m": rep["consensus_ladrc"]["drones"][leader]
                    ["max_tracking_error_m"],
                    "rms": {c: rep[c]["rms_formation_error_m"] for c, _ in CONTROLLERS}})
    return out


def table(got: list[dict]) -> str:
    lines = ["| d's scale | its peak [m/s^2] | the leader off the plan, max [m] | "
             + " | ".join(f"{label} RMS [m]" for _, label in CONTROLLERS) + " |",
             "| ---: | ---: | ---: | " + " | ".join("---:" for _ in CONTROLLERS) + " |"]
    for r in got:
        lines.append(f"| {r['scale']:.1f} | {r['peak_mps2']:.2f} | {r['departure_m']:.2f} | "
                     + " | ".join(cell(r["rms"][c]) for c, _ in CONTROLLERS) + " |")
    return "\n".join(lines)


def main() -> None:
    readme_blocks.main(__doc__, lambda: {BLOCK: table(rows())})


if __name__ == "__main__":
    main()
