"""Soak: twelve drones in real time for minutes, their processes' memory sampled as they fly.

    python bench/soak.py --minutes 10 [--processes 2] [--sample-s 5] [--json]

It flies ``scenarios/chain12_corners.toml`` (12 drones, each listening to the one ahead)
with its duration set to ``--minutes``, through ``swarm launch --realtime --processes P``
(two shards of six drones by default; ``--processes 12``: a process a drone), and every
``--sample-s`` seconds reads each process's memory from ``/proc/<pid>/status``:
``VmRSS`` and its parts ``RssAnon`` (heap, stacks: what a leak grows) and ``RssFile``
(mapped files: a drone's logs are ``.npy`` files mapped in memory and written in place,
so their pages become resident as the flight goes on, at a fixed rate per logged row;
the kernel may drop them once written back). After a warm-up (a quarter of the flight,
at most 60 s) and until the first drone process ends (after it the launcher reads every
log and writes the run directory, which takes memory once, at the end) it fits a line to
each and prints the slope in MB per hour, per process; the samples themselves are in the
JSON.

From the run's manifest: each drone's deadline misses, the age of the states it flew on,
sender to inbox (``message_delay_s``: median, p99, max; the figures below are the median
of the drones' medians, the largest p99 and the largest max), and what went missing. A
drone in real time sends every state to its talkers and listeners
(``swarm.link.lockstep.recipients``), so drone ``i`` should receive ``ticks_j + 1``
states of each neighbour ``j``; ``missing`` is the shortfall of what its inbox took of
each (``states_taken``), less one a neighbour (the last state of a neighbour that ends
after it does arrives after it stopped listening). ``refused`` adds up what the buses
counted and dropped (malformed, foreign run, wrong version, callback errors) and the
inboxes refused.

``--json`` prints one strict JSON object instead (the launcher's lines go to stderr).
A benchmark: it prints, it does not fail. The machine's load average is printed with
the figures: on a shared 2-core machine other work shows as deadline misses. So that a
miss can be told from its cause, each drone keeps when and how late its misses were
(``agents.drone.MISSES_KEPT``), the soak groups them into spells (misses of any drone
less than ``SPELL_GAP_S`` apart: a stall of the machine hits every drone at once), and
it samples the machine each minute: its load average and the shares of CPU time stolen
by the hypervisor (``steal``) and spent waiting for the disk (``iowait``).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from machine import facts

from swarm.analysis.rundir import dumps
from swarm.formation import consensus
from swarm.link.launch import split_shards
from swarm.scenario import load_scenario, scenario_to_toml

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = "chain12_corners"
FIELDS = ("VmRSS", "RssAnon", "RssFile")  # read from /proc/<pid>/status [kB]


def memory_kb(pid: int) -> dict[str, int] | None:
    """``FIELDS`` of a live process [kB], None once it is gone."""
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    got = {}
    for line in text.splitlines():
        name, _, rest = line.partition(":")
        if name in FIELDS:
            got[name] = int(rest.split()[0])
    return got if len(got) == len(FIELDS) else None


def slope_mb_per_h(t_s: list[float], kb: list[int]) -> float | None:
    """Least-squares slope of ``kb`` against ``t_s`` [MB/h] (None under 3 samples)."""
    if len(t_s) < 3:
        return None
    return float(np.polyfit(np.asarray(t_s) / 3600.0, np.asarray(kb) / 1024.0, 1)[0])


SPELL_GAP_S = 1.0
"""Deadline misses less than this apart, of any drones, are one spell."""


def miss_spells(missed: list[tuple[float, float, int]], gap_s: float = SPELL_GAP_S
                ) -> list[dict]:
    """The spells of deadline misses ``(t [s], late [s], drone id)``: runs of misses each
    less than ``gap_s`` after the one before, of any drone, with when each began and
    ended, how many misses and drones it took in, and how late the latest was."""
    spells: list[dict] = []
    for t, late, drone in sorted(missed):
        if not spells or t - spells[-1]["to_s"] >= gap_s:
            spells.append({"from_s": t, "to_s": t, "misses": 0, "drones": set(),
                           "worst_late_s": 0.0})
        sp = spells[-1]
        sp["to_s"] = t
        sp["misses"] += 1
        sp["drones"].add(drone)
        sp["worst_late_s"] = max(sp["worst_late_s"], late)
    return [{**sp, "drones": len(sp["drones"])} for sp in spells]


def cpu_times() -> dict[str, int]:
    """The machine's CPU time so far by kind, in clock ticks (``/proc/stat``'s ``cpu``
    line): ``steal`` is what a hypervisor gave to other guests, ``iowait`` idle waiting
    for the disk."""
    names = ("user", "nice", "system", "idle", "iowait", "irq", "softirq", "steal")
    try:
        first = Path("/proc/stat").read_text().splitlines()[0].split()
    except (OSError, IndexError):
        return {}
    return dict(zip(names, map(int, first[1:1 + len(names)]), strict=False))


def machine_sample(t_s: float, before: dict[str, int], now: dict[str, int]) -> list:
    """``[t, 1-minute load average, steal share, iowait share]`` of the machine's CPU
    time between two :func:`cpu_times` (shares None where ``/proc/stat`` says nothing)."""
    spent = sum(now.values()) - sum(before.values())

    def share(kind: str) -> float | None:
        if kind not in now or kind not in before or spent <= 0:
            return None
        return round((now[kind] - before[kind]) / spent, 4)

    return [round(t_s, 1), round(os.getloadavg()[0], 2), share("steal"), share("iowait")]


def soak(minutes: float, sample_s: float, say, processes: int = 2) -> dict:
    s = load_scenario(ROOT / "scenarios" / f"{SCENARIO}.toml")
    s = replace(s, duration_s=minutes * 60.0)
    # each process by the drones it flies (its first one writes its pid)
    groups = split_shards(s.drone_ids, processes)
    names = {g[0]: f"drone {g[0]}" if len(g) == 1 else f"drones {g[0]}-{g[-1]}"
             for g in groups}
    warmup_s = min(60.0, 0.25 * s.duration_s)
    with tempfile.TemporaryDirectory() as tmp:
        path, out = Path(tmp) / "soak.toml", Path(tmp) / "run"
        path.write_text(scenario_to_toml(s))
        log = (Path(tmp) / "launch.log").open("w")
        load0 = facts()["load_average_1min"]
        launcher = subprocess.Popen(
            [sys.executable, "-m", "swarm.cli", "launch", str(path), "--realtime",
             "--out", str(out), "--no-plots", "--processes", str(processes)],
            cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
        pids: dict[str, int] = {"launcher": launcher.pid}
        samples: dict[str, list[tuple[float, dict[str, int]]]] = {"launcher": []}
        t_start = None  # when every drone was flying (monotonic)
        machine: list[list] = []  # a machine_sample each minute
        cpu_before = cpu_times()
        flying_until = None  # the last sample at which every drone process still ran [s]
        next_say = 0.0
        while launcher.poll() is None:
            for first, name in names.items():  # (each drone writes its pid once it runs)
                f = out / "drones" / str(first) / "pid"
                if name not in pids and f.exists() and f.read_text().strip():
                    pids[name] = int(f.read_text())
                    samples[name] = []
            if t_start is None and len(pids) == len(groups) + 1:
                t_start = time.monotonic()
            now = time.monotonic()
            if t_start is not None:
                running = 0
                for name, pid in pids.items():
                    m = memory_kb(pid)
                    if m is not None:
                        samples[name].append((now - t_start, m))
                        running += name != "launcher"
                if running == len(groups):
                    flying_until = now - t_start
                if now >= next_say:
                    cpu_now = cpu_times()
                    machine.append(machine_sample(now - t_start, cpu_before, cpu_now))
                    cpu_before = cpu_now
                    rss = [v[-1][1]["VmRSS"] for k, v in samples.items() if v and k != "launcher"]
                    say(f"  t = {now - t_start:6.0f} s: drones' RSS {min(rss) / 1024:.1f}-"
                        f"{max(rss) / 1024:.1f} MB, load {os.getloadavg()[0]:.2f}")
                    next_say = now + 60.0
            time.sleep(sample_s if t_start is not None else 0.2)
        log.close()
        launched = (Path(tmp) / "launch.log").read_text()
        manifest = json.loads((out / "manifest.json").read_text())
    procs = {}
    for name, got in samples.items():
        kept = [(t, m) for t, m in got if warmup_s <= t <= (flying_until or 0.0)]
        procs[name] = {
            "samples": len(got),
            "rss_first_mb": got[0][1]["VmRSS"] / 1024 if got else None,
            "rss_last_mb": got[-1][1]["VmRSS"] / 1024 if got else None,
            **{f"{f.lower()}_slope_mb_per_h": slope_mb_per_h([t for t, _ in kept],
                                                             [m[f] for _, m in kept])
               for f in FIELDS},
            # the samples themselves: [t (s), VmRSS, RssAnon, RssFile (kB)]
            "series": [[round(t, 1), *(m[f] for f in FIELDS)] for t, m in got]}
    drones = manifest["drones"]
    g = consensus.build_graph(s)
    ids = s.drone_ids
    per = {}
    for j, i in enumerate(ids):
        d = drones[str(i)]
        if not isinstance(d, dict):
            per[str(i)] = {"summary": d}
            continue
        nbrs = {ids[k] for k in (*consensus.talkers(g, j), *consensus.listeners(g, j))}
        short = sum(max(0, drones[str(k)]["ticks"] + 1 - d["states_taken"].get(str(k), 0))
                    for k in nbrs if isinstance(drones[str(k)], dict))
        bus = d["bus"]  # (a shard's drones share one: its figures count once)
        per[str(i)] = {
            "deadline_misses": d["deadline_misses"],
            "message_delay_s": d["message_delay_s"],
            "missing": max(0, short - len(nbrs)),
            "refused": (d["conflicting_states"] + d["states_too_far_ahead"]
                        + (bus["malformed"] + bus["foreign_run"] + bus["wrong_version"]
                           + bus["callback_errors"] if i in names else 0)),
            "stale_neighbour_states": d["stale_neighbour_states"]}
    ok = [v for v in per.values() if "deadline_misses" in v]
    missed = [(t, late, i) for i in ids if isinstance(drones[str(i)], dict)
              for t, late in drones[str(i)].get("deadline_missed", [])]
    delays = [v["message_delay_s"] for v in ok if v["message_delay_s"]["count"]]
    return {
        "command": f"python bench/soak.py --minutes {minutes:g} --processes {processes} --json",
        "machine": facts(), "load_average_1min_at_start": load0,
        "scenario": SCENARIO, "drones": len(ids), "drone_processes": len(groups),
        "flight_s": s.duration_s,
        "status": manifest["status"], "warmup_s": warmup_s, "sample_s": sample_s,
        "fitted_until_s": flying_until,
        "launcher_said": launched.strip().splitlines()[-8:],
        "processes": procs,
        "deadline_misses": sum(v["deadline_misses"] for v in ok),
        # (of the first MISSES_KEPT misses of each drone: done.json keeps no more)
        "deadline_miss_spells": miss_spells(missed),
        # each minute: [t (s), 1-minute load average, steal share, iowait share]
        "machine_series": machine,
        "message_delay_s": {
            "median": float(np.median([d["median"] for d in delays])) if delays else None,
            "p99": max((d["p99"] for d in delays), default=None),
            "max": max((d["max"] for d in delays), default=None)},
        "missing_states": sum(v["missing"] for v in ok),
        "refused_messages": sum(v["refused"] for v in ok),
        "by_drone": per}


def report(r: dict, say) -> None:
    say(f"{r['scenario']}: {r['drones']} drones in {r['drone_processes']} processes in real "
        f"time for {r['flight_s']:.0f} s, "
        f"{r['status']}; load average {r['load_average_1min_at_start']} at the start, "
        f"{r['machine']['load_average_1min']} at the end")
    say(f"memory, sampled every {r['sample_s']:g} s, slopes fitted from {r['warmup_s']:.0f} s "
        f"to {r['fitted_until_s'] or 0:.0f} s (the last drone still flying):")
    say(f"{'process':>10} {'samples':>8} {'RSS first':>10} {'RSS last':>9} "
        f"{'VmRSS MB/h':>11} {'RssAnon MB/h':>13} {'RssFile MB/h':>13}")

    def f(x: float | None, digits: int = 2) -> str:
        return "-" if x is None else f"{x:.{digits}f}"

    for name, p in r["processes"].items():
        say(f"{name:>10} {p['samples']:>8} {f(p['rss_first_mb'], 1):>10} "
            f"{f(p['rss_last_mb'], 1):>9} {f(p['vmrss_slope_mb_per_h']):>11} "
            f"{f(p['rssanon_slope_mb_per_h']):>13} {f(p['rssfile_slope_mb_per_h']):>13}")
    anon = [p["rssanon_slope_mb_per_h"] for p in r["processes"].values()
            if p["rssanon_slope_mb_per_h"] is not None]
    rss = [p["vmrss_slope_mb_per_h"] for p in r["processes"].values()
           if p["vmrss_slope_mb_per_h"] is not None]
    say(f"largest slope: VmRSS {f(max(rss, default=None))} MB/h, "
        f"RssAnon {f(max(anon, default=None))} MB/h")
    ms = {k: None if v is None else v * 1e3 for k, v in r["message_delay_s"].items()}
    say(f"deadline misses {r['deadline_misses']}; message age p50 {f(ms['median'])} ms, "
        f"p99 {f(ms['p99'])} ms, max {f(ms['max'])} ms; missing states "
        f"{r['missing_states']}, refused messages {r['refused_messages']}")
    for sp in r.get("deadline_miss_spells", []):
        say(f"  missed from t = {sp['from_s']:.2f} s to {sp['to_s']:.2f} s: {sp['misses']} "
            f"misses of {sp['drones']} drones, the latest {1e3 * sp['worst_late_s']:.0f} ms late")


def main(minutes: float, sample_s: float, as_json: bool, processes: int = 2) -> dict:
    say = (lambda line: print(line, file=sys.stderr, flush=True)) if as_json else (
        lambda line: print(line, flush=True))
    r = soak(minutes, sample_s, say, processes)
    if as_json:
        print(dumps(r))
    else:
        report(r, say)
    return r


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--minutes", type=float, default=10.0, help="the flight [min]")
    p.add_argument("--sample-s", type=float, default=5.0, help="memory every S seconds")
    p.add_argument("--processes", type=int, default=2, metavar="P",
                   help="fly the drones in P processes (swarm launch --processes; 12: one "
                        "a drone); default 2")
    p.add_argument("--json", action="store_true", help="print one strict JSON object")
    ns = p.parse_args()
    main(ns.minutes, ns.sample_s, ns.json, ns.processes)
