"""How hard the leader is steered against what consensus buys: the README's figure and
table, generated.

    python docs/leader_accel.py           # print the table (Markdown), write the figure
    python docs/leader_accel.py --write   # and replace the table in README.md

``leader_detour`` flown with its one detour made harder and harder: the same 3 m
sidestep, going out and back over ramps from 4 s down to 1.2 s, so that the leader's
peak acceleration off the plan (``10 / sqrt(3) * offset / ramp^2``, swarm/formation/detour.py)
goes from about 1 to 12 m/s^2. Per ramp, the RMS formation error of consensus-LADRC,
consensus PD and decentralised PD (``swarm compare``'s figures, from
``swarm.analysis.compare.compare``). ``tests/test_readme.py`` recomputes the table and checks
what the README says of it. The figure is ``docs/leader_accel.png``.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import readme_blocks
from readme_blocks import cell

from swarm.analysis.compare import compare
from swarm.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = "leader_detour"
RAMPS_S = (4.0, 3.0, 2.0, 1.5, 1.2)
CONTROLLERS = (("consensus_ladrc", "consensus-LADRC"), ("consensus_pd", "consensus PD"),
               ("decentralised_pd", "decentralised PD"))
BLOCK = "leader-accel"
FIGURE = ROOT / "docs" / "leader_accel.png"


def peak_accel(offset_m: float, ramp_s: float) -> float:
    """The smoothstep detour's largest acceleration [m/s^2] (swarm/formation/detour.py)."""
    return 10.0 / math.sqrt(3.0) * offset_m / (ramp_s * ramp_s)


def rows() -> list[tuple[float, dict[str, float]]]:
    """Per ramp: the detour's peak acceleration [m/s^2] (what the leader is told; past
    its tilt limit it cannot fly it) and each controller's RMS formation error [m]."""
    s = load_scenario(ROOT / "scenarios" / f"{SCENARIO}.toml")
    d = s.leader.detours[0]
    out = []
    for ramp in RAMPS_S:
        harder = replace(s, leader=replace(s.leader, detours=(replace(d, ramp_s=ramp),)))
        rep = compare(harder, None)
        size = math.sqrt(sum(x * x for x in d.offset_m))
        out.append((peak_accel(size, ramp),
                    {c: rep[c]["rms_formation_error_m"] for c, _ in CONTROLLERS}))
    return out


def table(got: list[tuple[float, dict[str, float]]]) -> str:
    lines = ["| the detour's peak acceleration [m/s^2] | "
             + " | ".join(f"{label} RMS [m]" for _, label in CONTROLLERS) + " |",
             "| ---: | " + " | ".join("---:" for _ in CONTROLLERS) + " |"]
    for accel, rms in got:
        lines.append(f"| {accel:.2f} | " + " | ".join(cell(rms[c]) for c, _ in CONTROLLERS)
                     + " |")
    return "\n".join(lines)


def figure(got: list[tuple[float, dict[str, float]]], path: Path = FIGURE) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.0, 3.6), dpi=100)
    accel = [a for a, _ in got]
    for c, label in CONTROLLERS:
        ax.plot(accel, [r[c] for _, r in got], marker="o", label=label)
    ax.set_xlabel("the detour's peak acceleration [m/s$^2$]")
    ax.set_ylabel("RMS formation error [m]")
    ax.set_yscale("log")
    ax.set_title(f"{SCENARIO}: a 3 m detour, flown harder")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main() -> None:
    def generate() -> dict[str, str]:
        got = rows()
        figure(got)
        return {BLOCK: table(got)}

    readme_blocks.main(__doc__, generate)


if __name__ == "__main__":
    main()
