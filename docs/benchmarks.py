"""The benchmarks page's figures, from what the bench scripts printed with ``--json``
(kept in ``docs/bench/<script>.json``).

    python bench/engine.py --json > docs/bench/engine.json   # measure (each block names
                                                              # the command that did)
    python docs/benchmarks.py           # print the blocks (Markdown)
    python docs/benchmarks.py --write   # replace them in docs/benchmarks.md

``tests/test_bench_page.py`` checks that the page holds the blocks of the JSON files.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import readme_blocks

MEASURED = Path(__file__).resolve().parent / "bench"
SCRIPTS = ("engine", "env", "distributed", "web", "controllers", "export", "soak")
MACHINE = ("cores", "platform", "python", "load_average_1min")  # every script's facts
# What each renderer reads, beside "command" and "machine".
NEEDS = {
    "engine": ("hover", "triangle_wind", "swarm_run_paper_step_wall_s"),
    "env": ("seconds_per_case", "cases"),
    "distributed": ("seconds", "startup_s", "lockstep"),
    "web": ("repeat", "seconds", "scenario", "drones", "comm_hz", "pose_hz", "client",
            "median", "target_view_cpu_fraction_of_one_core"),
    "export": ("scenario", "drones", "duration_s", "log_hz", "target_s", "foxglove", "ros2"),
    "controllers": ("calls", "repeat", "interpreted_calls", "kinds", "ladrc_over_pd"),
    "soak": ("scenario", "drones", "drone_processes", "flight_s", "status", "warmup_s",
             "fitted_until_s", "processes", "deadline_misses", "message_delay_s",
             "missing_states", "refused_messages"),
}
# The issues' targets, which the blocks hold the figures against.
ENGINE_TARGET_DRONE_STEPS_PER_S = 1.0e6  # simulate(triangle_wind), one thread
DISTRIBUTED_TARGET_REAL_TIME_X = {3: 20.0, 12: 3.0}  # lock-step, mesh
SHARDS_TARGET_REAL_TIME_X = {(24, 2): 10.0, (100, 4): 1.0}  # (drones, processes): lock-step
SOAK_TARGET_RSS_SLOPE_MB_PER_H = 5.0  # every process
ENV_TARGET_DECISIONS_PER_S = 5_000.0  # parallel, 3 agents
ENV_TARGET_BATCHED_AGENT_STEPS_PER_S = 100_000.0  # batched, the best case


def block_name(script: str) -> str:
    return f"bench-{script}"


def measured(script: str) -> dict:
    """``docs/bench/<script>.json``, read as strict JSON (NaN or Infinity refused)."""
    return readme_blocks.measured(MEASURED / f"{script}.json")


def _n(v: float | None, digits: int = 0) -> str:
    """A figure with thousands separated, ``-`` where there is none."""
    return "-" if v is None else f"{v:,.{digits}f}"


def _pct(fraction: float) -> str:
    return f"{100 * fraction:.0f} %"


def _span(values: list[float], scale: float = 1.0) -> str:
    """One figure, or the lowest and highest of several."""
    lo, hi = _n(min(values) / scale), _n(max(values) / scale)
    return lo if lo == hi else f"{lo}-{hi}"


def _met(ok: bool) -> str:
    return "met" if ok else "not met"


def _head(script: str, r: dict) -> str:
    """The command that measured the figures and what it ran on."""
    m = r["machine"]
    jit = (f", numba {m['numba']}" if "numba" in m else "") + (
        f" on {m['numba_threads']} threads" if "numba_threads" in m else "")
    load = m["load_average_1min"]
    return (f"`{r['command']} > docs/bench/{script}.json`: one run on a {m['cores']}-core "
            f"machine ({m['platform']}, Python {m['python']}{jit}), its 1-minute load "
            f"average {_n(load, 1)} at the end.")


def _table(header: tuple[str, ...], rows: list[tuple[str, ...]]) -> str:
    lines = ["| " + " | ".join(header) + " |",
             "| " + " | ".join(["---"] + ["---:"] * (len(header) - 1)) + " |"]
    return "\n".join([*lines, *("| " + " | ".join(row) + " |" for row in rows)])


def engine(r: dict) -> str:
    threads = r["machine"]["numba_threads"]
    hover = _table(
        ("drones", "serial kernel", "parallel, 1 thread", f"parallel, {threads} threads",
         f"{threads} threads / 1", "x real time (1 kHz, 1 thread)"),
        [(f"{h['drones']:,}", _n(h["serial_drone_steps_per_s"]),
          _n(h["one_thread_drone_steps_per_s"]), _n(h["all_threads_drone_steps_per_s"]),
          _n(h["all_over_one_thread_ratio"], 2),
          _n(h["one_thread_real_time_x"], 1 if h["one_thread_real_time_x"] >= 1 else 2))
         for h in r["hover"]])
    t = r["triangle_wind"]
    rate = t["drone_steps_per_s"]
    tri = _table(
        ("`simulate(triangle_wind)`, one thread", "figure"),
        [("drone-steps/s", _n(rate)),
         ("three calm hovering drones, drone-steps/s",
          _n(t["calm_three_drones_drone_steps_per_s"])),
         ("triangle_wind / calm", _pct(rate / t["calm_three_drones_drone_steps_per_s"])),
         ("time outside the compiled exchange loop", _pct(t["outside_compiled_loop_fraction"])),
         ("the wind's share of the loop", _pct(t["wind_fraction_of_loop"])),
         ("whole `swarm run scenarios/paper_step.toml --no-plots` process, s",
          _n(r["swarm_run_paper_step_wall_s"], 2))])
    goal = ENGINE_TARGET_DRONE_STEPS_PER_S
    target = (f"Target: `simulate(triangle_wind)` at {_n(goal)} drone-steps/s or more on one "
              f"thread: {_met(rate >= goal)} in this run.")
    return "\n\n".join([_head("engine", r), "Hovering drones, drone-steps/s:", hover, tri,
                        target])


def env(r: dict) -> str:
    rows = r["cases"]
    table = _table(("form", "agents", "copies", "decisions/s", "agent-steps/s",
                    "engine share"),
                   [(c["form"], str(c["agents"]), str(c["copies"]), _n(c["decisions_per_s"]),
                     _n(c["agent_steps_per_s"]), _pct(c["engine_fraction"])) for c in rows])
    three = next(c["decisions_per_s"] for c in rows
                 if c["form"] == "parallel" and c["agents"] == 3)
    best = max((c for c in rows if c["form"] == "batched"),
               key=lambda c: c["agent_steps_per_s"])
    batched = best["agent_steps_per_s"]
    target = (f"Targets: {_n(ENV_TARGET_DECISIONS_PER_S)} parallel decisions/s with three "
              f"agents, {_met(three >= ENV_TARGET_DECISIONS_PER_S)} in this run; "
              f"{_n(ENV_TARGET_BATCHED_AGENT_STEPS_PER_S)} batched agent-steps/s, "
              f"{_met(batched >= ENV_TARGET_BATCHED_AGENT_STEPS_PER_S)} (the best batched "
              f"case, {best['copies']} copies of {best['agents']} agents).")
    return "\n\n".join([_head("env", r) + f" The best of three windows of "
                        f"{r['seconds_per_case'] / 3:g} s a case.", table, target])


def distributed(r: dict) -> str:
    s = r["startup_s"]
    rows = r["lockstep"]
    table = _table(("drones", "topology", "ticks/s", "x real time", "in-process x real time",
                    "bare barrier ticks/s", "drone CPU us/tick", "its loop's us/tick"),
                   [(str(x["drones"]), x["topology"], _n(x["ticks_per_s"]),
                     _n(x["real_time_x"], 1), _n(x["in_process_real_time_x"]),
                     _n(x["bare_barrier_ticks_per_s"]), _n(x["drone_cpu_us_per_tick"]),
                     _n(x["loop_cpu_us_per_tick"])) for x in rows])
    mesh = {x["drones"]: x["real_time_x"] for x in rows if x["topology"] == "mesh"}
    targets = "; ".join(f"{n} drones at least {t:g}x real time: {mesh[n]:.1f}x, "
                        f"{_met(mesh[n] >= t)}"
                        for n, t in DISTRIBUTED_TARGET_REAL_TIME_X.items() if n in mesh)
    comm = rows[0]["comm_hz"] if rows else None
    return "\n\n".join([
        _head("distributed", r) + f" Each launch flies {r['seconds']:g} s at comm_hz "
        f"{_n(comm)}.",
        f"Warm launch of `triangle_wind`, spawn to first tick: "
        f"{', '.join(f'{t:.2f}' for t in s)} s.",
        table,
        f"Targets (mesh, the topology `--topology auto` picks for a V): {targets}.",
        *_shards(r.get("shards", []))])


def _shards(rows: list[dict]) -> list[str]:
    """The launches in shards (``--processes``): their table and targets, if measured."""
    if not rows:
        return []
    table = _table(("drones", "processes", "ticks/s", "x real time",
                    "loop CPU us per drone-tick"),
                   [(str(x["drones"]), str(x["processes"]), _n(x["ticks_per_s"]),
                     _n(x["real_time_x"], 1), _n(x["loop_cpu_us_per_drone_tick"]))
                    for x in rows])
    got = {(x["drones"], x["processes"]): x["real_time_x"] for x in rows}
    targets = "; ".join(f"{n} drones in {p} processes at least {t:g}x real time: "
                        f"{got[n, p]:.2f}x, {_met(got[n, p] >= t)}"
                        for (n, p), t in SHARDS_TARGET_REAL_TIME_X.items() if (n, p) in got)
    return ["Shards (`swarm launch --processes P`), the same V:", table,
            f"Targets: {targets}."]


def web(r: dict) -> str:
    m, reps = r["median"], r["repeats"]
    kib = [x["launch_web"].get("client_bytes_per_s") for x in reps]
    states = [x["launch_web"]["states_per_s"] for x in reps]
    rows = [("`swarm launch --web`", f"{100 * m['launch_web_cpu_fraction_of_one_core']:.1f}")]
    for key, label in (("launcher_alone_cpu_fraction_of_one_core", "the launcher alone"),
                       ("view_cpu_fraction_of_one_core", "the view (the difference)"),
                       ("bare_viser_cpu_fraction_of_one_core", "bare viser, same pose rate")):
        if key in m:
            rows.append((label, f"{100 * m[key]:.1f}"))
    table = _table(("process", "CPU, % of one core (median)"), rows)
    target = r["target_view_cpu_fraction_of_one_core"]
    view = m.get("view_cpu_fraction_of_one_core")
    verdict = ("" if view is None else f": {_met(view < target)} in this run")
    traffic = (f"The view received {_span(states)} states/s"
               + ("" if None in kib else f" and sent its client {_span(kib, 1024)} KiB/s")
               + ".")
    return "\n\n".join([
        _head("web", r) + f" {r['repeat']} repeat{'s' * (r['repeat'] != 1)} of a "
        f"{r['seconds']:g} s window, each process fresh;"
        f" `{r['scenario']}`: states at {r['comm_hz']:g} Hz from each of its "
        f"{r['drones']} drones, poses at {r['pose_hz']:g} Hz, {r['client']}.",
        table, traffic, f"Target: the view under {100 * target:g} % of one core{verdict}."])


def controllers(r: dict) -> str:
    rows = [(f"`{k}`", f"{x['compiled']['best_us']:.3f} ({x['compiled']['median_us']:.3f})",
             f"{x['interpreted']['best_us']:.1f} ({x['interpreted']['median_us']:.1f})",
             f"{x['compiled_over_pd']:.2f}", f"{x['interpreted_over_pd']:.2f}",
             f"{x['budget_1khz_pct_compiled']:.3f}")
            for k, x in r["kinds"].items()]
    table = _table(("kind", "compiled, us best (median)", "JIT off, us best (median)",
                    "x PD compiled", "x PD JIT off", "% of 1 kHz, compiled"), rows)
    lp = r["ladrc_over_pd"]
    qp = (r["kinds"].get("mpc", {}).get("compiled", {}).get("qp") or {}).get("solve_us")
    mpc = ("" if not qp else f" `mpc`'s QP (compiled): median {qp['median']:.0f} us a solve, "
           f"p99 {qp['p99']:.0f}, over {qp['count']:,} solves.")
    return "\n\n".join([
        _head("controllers", r) + f" Compiled: {r['calls']:,} calls x {r['repeat']}; JIT "
        f"off (`NUMBA_DISABLE_JIT=1`): {r['interpreted_calls']:,} calls x {r['repeat']}.",
        table,
        f"LADRC/PD per update: {lp['compiled']:.2f} compiled, {lp['interpreted']:.2f} with "
        f"the JIT off; the paper's (15 % against 5 % of a Cortex-M4 at 1 kHz): "
        f"{lp['paper']:.2f}.{mpc}"])


def export(r: dict) -> str:
    rows = [(label, f"{x['median_s']:.2f}",
             f"{min(x['seconds']):.2f}-{max(x['seconds']):.2f}", _n(x["messages"]),
             f"{x['bytes'] / 1e6:.1f}")
            for label, x in (("Foxglove schemas and JSON", r["foxglove"]),
                             ("ROS 2 (`--ros2`, CDR)", r["ros2"]))]
    table = _table(("export", "s (median)", "s (range)", "messages", "MB"), rows)
    worst = max(r["foxglove"]["median_s"], r["ros2"]["median_s"])
    return "\n\n".join([
        _head("export", r) + f" `{r['scenario']}`: {r['drones']} drones, "
        f"{r['duration_s']:g} s logged at {r['log_hz']:g} Hz, each export "
        f"{len(r['foxglove']['seconds'])} times.",
        table, f"Target: under {r['target_s']:g} s: {_met(worst < r['target_s'])} in this run."])


def soak(r: dict) -> str:
    return "\n\n".join([_head("soak", r), *_soak(r)])


def _soak(r: dict) -> list[str]:
    """The soak's figures: each process's memory slope, then the link's, and the
    targets."""
    rows = [(name, _n(p["rss_first_mb"], 1), _n(p["rss_last_mb"], 1),
             _n(p["vmrss_slope_mb_per_h"], 2), _n(p["rssanon_slope_mb_per_h"], 2))
            for name, p in r["processes"].items()]
    table = _table(("process", "RSS first [MB]", "RSS last [MB]", "VmRSS slope [MB/h]",
                    "RssAnon slope [MB/h]"), rows)
    slopes = [p["vmrss_slope_mb_per_h"] for p in r["processes"].values()]
    worst = max((x for x in slopes if x is not None), default=None)
    age = {k: None if v is None else 1e3 * v for k, v in r["message_delay_s"].items()}
    ok_rss = worst is not None and None not in slopes and worst < SOAK_TARGET_RSS_SLOPE_MB_PER_H
    lost = r["missing_states"] + r["refused_messages"]
    return [f"`{r['scenario']}`: {r['drones']} drones in {r['drone_processes']} processes "
            f"in real time for {r['flight_s'] / 60:g} minutes ({r['status']}); memory "
            f"slopes fitted from {r['warmup_s']:g} s to {_n(r['fitted_until_s'])} s:",
            table,
            f"Deadline misses {r['deadline_misses']}; message age p50 {_n(age['median'], 2)} "
            f"ms, p99 {_n(age['p99'], 2)} ms, max {_n(age['max'], 2)} ms; missing states "
            f"{r['missing_states']}, refused messages {r['refused_messages']}.",
            f"Targets: every process's RSS slope under "
            f"{SOAK_TARGET_RSS_SLOPE_MB_PER_H:g} MB/h: {_n(worst, 2)} MB/h at most, "
            f"{_met(ok_rss)}; no deadline miss: {_met(r['deadline_misses'] == 0)}; no "
            f"message dropped: {_met(lost == 0)}."]


RENDERERS: dict[str, Callable[[dict], str]] = {
    "engine": engine, "env": env, "distributed": distributed, "web": web,
    "controllers": controllers, "export": export, "soak": soak}


def render(script: str, r: dict) -> str:
    """The block of ``script``'s measured figures ``r`` (its ``--json`` object)."""
    return RENDERERS[script](r)


README_SHARDS = "readme-shards"
"""The README's block: the shards' table of the distributed bench."""


def readme_shards(r: dict) -> str:
    """The README's figures of launches in shards, from the distributed bench's."""
    return "\n\n".join([
        f"`{r['command']}` on a {r['machine']['cores']}-core machine, each launch "
        f"{r['seconds']:g} s of a V, lock-step:", *_shards(r.get("shards", []))[1:]])


README_SOAK = "readme-soak"
"""The README's block: the soak's figures."""
LONG_SOAK = "soak-60min"
"""The saved run of a longer soak (``bench/soak.py --minutes 60``), beside the 10-minute
one whose targets the blocks check: the README's figure over an hour."""


def readme_soak(r: dict, long: dict) -> str:
    """The README's figures of the soak, from its saved runs: the one the targets are
    set for, and the longer one."""
    return "\n\n".join([f"`{r['command']}` on a {r['machine']['cores']}-core machine:",
                         *_soak(r), long_soak(long)])


def long_soak(r: dict) -> str:
    """One paragraph of a longer soak's figures."""
    slopes = [p["vmrss_slope_mb_per_h"] for p in r["processes"].values()]
    each = [d["deadline_misses"] for d in r["by_drone"].values()]
    return (f"Over {r['flight_s'] / 60:g} minutes (`{r['command']}`, "
            f"{r['drone_processes']} drone processes, {r['status']}, the 1-minute load "
            f"average {_n(r['load_average_1min_at_start'], 2)} at the start and "
            f"{_n(r['machine']['load_average_1min'], 2)} at the end): every process's RSS "
            f"slope {_n(max(slopes), 2)} MB/h at most; {r['deadline_misses']} deadline "
            f"misses ({min(each)}-{max(each)} a drone){_spells(r)}; "
            f"message age max {_n(1e3 * r['message_delay_s']['max'], 1)} ms; missing states "
            f"{r['missing_states']}, refused messages {r['refused_messages']}.")


def _spells(r: dict) -> str:
    """When a soak's deadline misses came, and what the machine did meanwhile (a run
    saved before the soak kept them says nothing)."""
    spells, machine = r.get("deadline_miss_spells"), r.get("machine_series")
    if not spells:
        return ""
    longest = max(sp["to_s"] - sp["from_s"] for sp in spells)
    said = (f", in {len(spells)} spells (the longest {_n(longest, 2)} s from its first "
            f"missed tick to its last; up to {max(sp['drones'] for sp in spells)} drones "
            f"at once; the latest tick "
            f"{_n(1e3 * max(sp['worst_late_s'] for sp in spells), 0)} ms late)")
    steal = [m[2] for m in machine or [] if m[2] is not None]
    if steal:
        said += (f", the hypervisor's steal at most {_n(100 * max(steal), 1)} % of the CPU "
                 "in a minute")
    return said


def generate() -> dict[str, str]:
    return {**{block_name(s): render(s, measured(s)) for s in SCRIPTS},
            README_SHARDS: readme_shards(measured("distributed")),
            README_SOAK: readme_soak(measured("soak"), measured(LONG_SOAK))}


def main() -> None:
    readme_blocks.main(__doc__, generate)


if __name__ == "__main__":
    main()
