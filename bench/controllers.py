"""Benchmark: microseconds per control update of each flight-controller kind.

    python bench/controllers.py [--calls 100000] [--repeat 5] [--interpreted-calls 2000]
                                [--json]

What is measured: one call of :func:`swarm.control.cascade.cascade_kernel` (outer
position loop, the kind's inner loops, allocation to rotor speeds) for one drone that
hovers at its reference (state and reference both at (0, 0, 5) m, yaw 0, at rest; the
plant is not stepped, so every call sees the same measurement and takes the same
branches: a best case for the CPU's caches and branch prediction). The gains and the
controller state come from a :class:`swarm.engine.sim.DroneSet` of ``scenarios/paper_step.toml``
with its drone moved to the hover point and ``controller.kind`` replaced.

How:

* **compiled**: a small ``@numba.njit`` loop calls the kernel ``--calls`` times; one
  warm-up call of the loop first (``calls / 10`` updates: compilation, the ``mpc``
  solver's first solves), then ``--repeat`` timed calls; best and median per update are
  reported. Every kind is measured, and ``plain_pd`` (``docs/user_controller.py``, a
  user's kind in plain Python, called through ``numba.objmode``).
* **mpc**: its QP is solved every ``1 / rate_hz`` s (every 20th call at 1 kHz and
  50 Hz), so its per-call figure is the QP amortised over its rate; the solve time per
  QP is the median of :meth:`swarm.control.mpc.Mpc.stats` over the timed repeats.
* **interpreted**: the same loop and kernel in a subprocess with ``NUMBA_DISABLE_JIT=1``
  (the same source run by CPython), ``--interpreted-calls`` calls per repeat.

Then the ratio to PD, the share of a 1 kHz budget (1000 us) one update takes here, and
the LADRC/PD ratio beside the paper's claim (LADRC 15 % and PD 5 % of a Cortex-M4's CPU
at 1 kHz: a ratio of 3). Ratios use the best figure of each kind (the least disturbed by
other load).

Noise: figures move 20-40 % within minutes on a shared machine; compare kinds measured
in the same run. A benchmark, not a test: it prints figures and never fails on a slow
machine. ``--json`` prints one strict JSON object instead of the table.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
from pathlib import Path

import numba

from swarm.analysis import timing
from swarm.analysis.rundir import dumps
from swarm.control import kinds
from swarm.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
USER_MODULE = ROOT / "docs" / "user_controller.py"  # registers "plain_pd"
USER_KIND = "plain_pd"
BUDGET_US = 1000.0  # one sample at 1 kHz [us]
# The paper's claim: CPU share of a Cortex-M4 at 1 kHz, LADRC against PD.
PAPER_LADRC_PCT, PAPER_PD_PCT = 15.0, 5.0  # [%]
NOISE = 0.4  # the run-to-run spread of these figures on a shared machine (fraction)


def measure(kind: str, calls: int, repeat: int) -> dict:
    """Per-update wall time of ``kind`` [us] (:func:`swarm.analysis.timing.measure` on a
    drone of ``paper_step.toml`` hovering at its reference): best and median of ``repeat``
    loops of ``calls``; for ``mpc`` also its QP solve times."""
    return timing.measure(load_scenario(ROOT / "scenarios" / "paper_step.toml"), kind,
                          calls, repeat)


def interpreted(names: list[str], calls: int, repeat: int) -> dict[str, dict]:
    """:func:`measure` of each kind in ``names`` in a subprocess with numba's JIT off."""
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", "--calls", str(calls),
           "--repeat", str(repeat), "--kinds", ",".join(names)]
    done = subprocess.run(cmd, cwd=ROOT, env=env, check=True, capture_output=True, text=True)
    return json.loads(done.stdout)


def machine() -> dict:
    """What the figures were measured on."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        load = os.getloadavg()[0]
    except OSError:
        load = float("nan")
    return {"cpu": cpu, "cores": os.cpu_count(), "platform": platform.platform(),
            "load_average_1min": load, "python": platform.python_version(),
            "numba": numba.__version__}


def main(calls: int = 100_000, repeat: int = 5, interpreted_calls: int = 2_000,
         as_json: bool = False) -> dict:
    """Measure every kind, print the table (or the JSON object), return the figures."""
    kinds.load_module(str(USER_MODULE))
    names = [*kinds.BUILTIN, USER_KIND]
    compiled = {k: measure(k, calls, repeat) for k in names}
    plain = interpreted(names, interpreted_calls, repeat)
    pd_c, pd_i = compiled["pd"]["best_us"], plain["pd"]["best_us"]
    rows = {}
    for k in names:
        cb, ib = compiled[k]["best_us"], plain[k]["best_us"]
        rows[k] = {"compiled": compiled[k], "interpreted": plain[k],
                   "compiled_over_pd": cb / pd_c, "interpreted_over_pd": ib / pd_i,
                   "interpreted_over_compiled": ib / cb,
                   "budget_1khz_pct_compiled": 100.0 * cb / BUDGET_US,
                   "budget_1khz_pct_interpreted": 100.0 * ib / BUDGET_US}
    paper = PAPER_LADRC_PCT / PAPER_PD_PCT
    command = (f"python bench/controllers.py --calls {calls} --repeat {repeat} "
               f"--interpreted-calls {interpreted_calls} --json")
    result = {"command": command, "machine": machine(), "calls": calls, "repeat": repeat,
              "interpreted_calls": interpreted_calls, "kinds": rows,
              "ladrc_over_pd": {"compiled": rows["ladrc"]["compiled_over_pd"],
                                "interpreted": rows["ladrc"]["interpreted_over_pd"],
                                "paper": paper}}
    if as_json:
        print(dumps(result))
    else:
        report(result)
    return result


def report(r: dict) -> None:
    """The table and the LADRC/PD line."""
    m = r["machine"]
    print(f"{m['cpu']}, {m['cores']} cores, load {m['load_average_1min']:.2f}; "
          f"Python {m['python']}, numba {m['numba']}")
    print(f"compiled: {r['calls']} calls x {r['repeat']}; interpreted (NUMBA_DISABLE_JIT=1): "
          f"{r['interpreted_calls']} calls x {r['repeat']}; us per update, best (median)")
    print(f"{'kind':>16} {'compiled us':>17} {'interpreted us':>19} {'x PD comp':>10} "
          f"{'x PD interp':>12} {'interp/comp':>12} {'% of 1 kHz comp':>16} "
          f"{'% interp':>9}")
    for k, row in r["kinds"].items():
        c, i = row["compiled"], row["interpreted"]
        print(f"{k:>16} {c['best_us']:>7.3f} ({c['median_us']:>7.3f}) "
              f"{i['best_us']:>8.1f} ({i['median_us']:>8.1f}) "
              f"{row['compiled_over_pd']:>10.2f} {row['interpreted_over_pd']:>12.2f} "
              f"{row['interpreted_over_compiled']:>12.0f} "
              f"{row['budget_1khz_pct_compiled']:>16.4f} "
              f"{row['budget_1khz_pct_interpreted']:>9.2f}")
    for label, key in (("compiled", "compiled"), ("interpreted", "interpreted")):
        qp = r["kinds"]["mpc"][key].get("qp") or {}
        s = qp.get("solve_us")
        if s:
            print(f"mpc QP ({label}): median {s['median']:.1f} us per solve, p99 "
                  f"{s['p99']:.1f}, max {s['max']:.1f}, {s['count']} solves, "
                  f"{qp['failures']} failed")
    lp = r["ladrc_over_pd"]
    lc, li = r["kinds"]["ladrc"], r["kinds"]["pd"]
    print(f"LADRC/PD per update: compiled {lp['compiled']:.2f}, interpreted "
          f"{lp['interpreted']:.2f}; the paper's claim ({PAPER_LADRC_PCT:g} % against "
          f"{PAPER_PD_PCT:g} % of a Cortex-M4 at 1 kHz): {lp['paper']:.2f}. Ours over the "
          f"paper's: compiled {lp['compiled'] / lp['paper']:.2f}, interpreted "
          f"{lp['interpreted'] / lp['paper']:.2f}.")
    for label in ("compiled", "interpreted"):
        off = abs(lp[label] / lp["paper"] - 1.0)
        verdict = "more" if off > NOISE else "less"
        print(f"  {label}: {lp[label]:.2f} against {lp['paper']:g} differs by {off:.0%}, "
              f"{verdict} than the {NOISE:.0%} run-to-run noise of these figures")
    print(f"Share of a 1 kHz budget ({BUDGET_US:g} us) one update takes here: LADRC "
          f"{lc['budget_1khz_pct_compiled']:.4f} % compiled, "
          f"{lc['budget_1khz_pct_interpreted']:.2f} % interpreted; PD "
          f"{li['budget_1khz_pct_compiled']:.4f} % compiled, "
          f"{li['budget_1khz_pct_interpreted']:.2f} % interpreted (the paper: "
          f"{PAPER_LADRC_PCT:g} % and {PAPER_PD_PCT:g} %, on its Cortex-M4).")


def worker(names: list[str], calls: int, repeat: int) -> None:
    """The interpreted measurement (run with ``NUMBA_DISABLE_JIT=1``): JSON on stdout."""
    kinds.load_module(str(USER_MODULE))
    print(dumps({k: measure(k, calls, repeat) for k in names}, indent=None))


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=100_000,
                        help="control updates per timed loop (compiled)")
    parser.add_argument("--repeat", type=int, default=5, help="timed loops per kind")
    parser.add_argument("--interpreted-calls", type=int, default=2_000,
                        help="control updates per timed loop with the JIT off")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--kinds", default="", help=argparse.SUPPRESS)
    ns = parser.parse_args()
    if ns.worker:
        worker(ns.kinds.split(","), ns.calls, ns.repeat)
    else:
        main(ns.calls, ns.repeat, ns.interpreted_calls, ns.json)
