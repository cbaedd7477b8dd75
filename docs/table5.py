"""The README's controller section: its tables (the paper's Table 5 measured), generated
from what ``swarm compare SCENARIO --controllers ... --json`` prints, and the user
controller it shows (``docs/user_controller.py``, which the tests run).

    python docs/table5.py           # print the tables (Markdown)
    python docs/table5.py --write   # replace them in README.md

The timings (``update_us``, the MPC's solve time) are left out: they change from run to
run; ``bench/controllers.py`` measures them. ``tests/test_readme.py`` checks that
README.md holds these tables, to the printed digits.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import readme_blocks

from swarm.analysis.compare_kinds import PAPER, compare_kinds, measure
from swarm.control.kinds import BUILTIN
from swarm.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
TABLE5 = ("paper_step", "triangle_wind")  # with every built-in kind
PAYLOAD = "payload_hover"  # fixed against adaptive b0
PAYLOAD_KINDS = ("ladrc", "adaptive_ladrc", "pd")
GAMMAS = (10.0, 30.0)  # faster adaptation rates, beside the default [1/s]
BLOCKS = {"paper_step": "table5-step", "triangle_wind": "table5-formation",
          PAYLOAD: "table5-payload"}


def _scenario(name: str):
    return load_scenario(ROOT / "scenarios" / f"{name}.toml")


def reports() -> dict[str, dict]:
    """``{scenario: compare report}``, and for the payload the faster adaptation rates
    (``adaptive_ladrc, gamma_z = G`` rows)."""
    out = {name: compare_kinds(_scenario(name), list(BUILTIN), None, timed=False)
           for name in TABLE5}
    s = _scenario(PAYLOAD)
    rep = compare_kinds(s, list(PAYLOAD_KINDS), None, timed=False)
    for gamma in GAMMAS:
        fast = replace(s, controller=replace(s.controller, adaptive_ladrc=replace(
            s.controller.adaptive_ladrc, gamma_z=gamma)))
        label = f"adaptive_ladrc, gamma_z = {gamma:g}"
        rep[label] = measure(fast, "adaptive_ladrc", timed=False)[0]
        rep["kinds"].append(label)
    out[PAYLOAD] = rep
    return out


def _c(v: float | None, digits: int = 3) -> str:
    return "-" if v is None or v != v else f"{v:.{digits}f}"


def _paper(kind: str) -> str:
    p = PAPER.get(kind)
    return "-" if p is None else (f"{p['settling_s']} s, {p['overshoot_pct']} %, "
                                  f"{p['rejection']}, {p['complexity']}")


def step_table(r: dict) -> str:
    lines = ["| controller | settling [s] | overshoot [%] | rejection RMS / max [m] | "
             "worst RMS, plants 20 % off [m] | chattering | the paper: settling, "
             "overshoot, rejection, complexity |",
             "| --- | ---: | ---: | ---: | ---: | ---: | --- |"]
    for k in r["kinds"]:
        x = r[k]
        lines.append(f"| {k} | {_c(x['settling_s'], 2)} | {_c(x['overshoot_pct'], 1)} | "
                     f"{_c(x['rejection_rms_m'])} / {_c(x['rejection_max_m'])} | "
                     f"{_c(x['robust_worst_rejection_rms_m'])} | {_c(x['chattering'], 2)} | "
                     f"{_paper(k)} |")
    return "\n".join(lines)


def formation_table(r: dict) -> str:
    lines = ["| controller (consensus, pva) | RMS / max formation [m] | RMS / max tracking "
             "[m] | worst RMS tracking, plants 20 % off [m] | chattering |",
             "| --- | ---: | ---: | ---: | ---: |"]
    for k in r["kinds"]:
        x = r[k]
        lines.append(f"| {k} | {_c(x['rms_formation_error_m'])} / "
                     f"{_c(x['max_formation_error_m'])} | {_c(x['rejection_rms_m'])} / "
                     f"{_c(x['rejection_max_m'])} | {_c(x['robust_worst_rejection_rms_m'])} | "
                     f"{_c(x['chattering'], 2)} |")
    return "\n".join(lines)


def payload_table(r: dict) -> str:
    bands = list(r[r["kinds"][0]]["payload"]["recovery_s"])  # [m], as keys
    head = ["controller", "RMS / max tracking, 5 s after the payload [m]",
            *(f"back within {float(b) * 1000:g} mm after [s]" for b in bands),
            "worst RMS, plants 20 % off [m]"]
    lines = ["| " + " | ".join(head) + " |", "| --- |" + " ---: |" * (len(head) - 1)]
    for k in r["kinds"]:
        x, p = r[k], r[k]["payload"]
        cells = [k, f"{_c(p['rms_m'])} / {_c(p['max_m'])}",
                 *(_c(p["recovery_s"][b], 2) for b in bands),
                 _c(x["robust_worst_rejection_rms_m"])]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


USER_BLOCK = "user-controller"


def user_controller() -> str:
    """The README's copy of ``docs/user_controller.py``."""
    return "```python\n" + (ROOT / "docs" / "user_controller.py").read_text().rstrip() + "\n```"


def tables(reps: dict[str, dict]) -> dict[str, str]:
    """The README blocks by name."""
    return {BLOCKS["paper_step"]: step_table(reps["paper_step"]),
            BLOCKS["triangle_wind"]: formation_table(reps["triangle_wind"]),
            BLOCKS[PAYLOAD]: payload_table(reps[PAYLOAD]), USER_BLOCK: user_controller()}


def main() -> None:
    readme_blocks.main(__doc__, lambda: tables(reports()))

if __name__ == "__main__":
    main()
