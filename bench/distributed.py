"""Benchmark: the distributed engine (one process per drone over Zenoh, lock-step)
beside the in-process engine on the same scenario, in one run.

    python bench/distributed.py [--seconds 10] [--json]

First the quick start's warm start-up: spawn to first tick of three launches of
``triangle_wind``. Then, for N = 3, 6, 12 drones (a V behind the triangle_wind leader,
comm_hz = 50) it prints lock-step ticks per second, the real-time factor, the in-process
engine's factor, and the CPU a drone process used per tick (all its threads, and its
loop's own thread). Wall time counts from the start command to the last drone's last
state (process start and Zenoh discovery excluded). Beside each row it measures the bare
barrier: N processes that only exchange state messages over the same bus and feed as the drones
(``ZenohBus`` + ``StateInbox``, in the same topology, the star through the launcher's
``Coordinator``, each addressing and waiting as a drone does: ``agents.drone.recipients``
and ``wait_turn``), no plant, no controller, no launcher: the ceiling the drones work
under. Last, shards (``swarm launch --processes P``): a V of 24 drones in 2 processes
beside the same in 24, and of 100 drones in 4 (``--shards``: only these). ``--json``
prints the same figures as one strict JSON object instead (the
machine's facts beside them; each key names its unit; the launcher's own lines go to
stderr meanwhile). A benchmark: it prints, it does not fail.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import multiprocessing
import os
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path

import numpy as np
from machine import facts

from agents.drone import batch_scheduling
from swarm.analysis.rundir import dumps
from swarm.engine.sim import simulate
from swarm.formation import consensus
from swarm.link.launch import Coordinator, LaunchOptions, launch
from swarm.link.lockstep import KEEP_SENT, RESEND_S, StateInbox, recipients, wait_turn
from swarm.link.messages import StateMessage
from swarm.link.transport import Endpoints, ZenohBus, free_tcp_endpoint
from swarm.scenario import DroneSpec, Formation, load_scenario, scenario_to_toml

ROOT = Path(__file__).resolve().parent.parent


def v_formation(n: int, seconds: float):
    base = load_scenario(ROOT / "scenarios" / "triangle_wind.toml")
    drones = [base.drones[0]]
    for k in range(1, n):
        side = 1 if k % 2 else -1
        rank = (k + 1) // 2
        off = (-1.3 * rank, 0.75 * rank * side, 0.0)
        start = tuple(a + b for a, b in zip(base.drones[0].initial_position_m, off, strict=True))
        drones.append(DroneSpec(id=k, initial_position_m=start, offset_m=off))
    # Each follower listens to the one ahead on its side (the first pair to the leader).
    edges = tuple((k, 0 if k <= 2 else k - 2) for k in range(1, n))
    return replace(base, name=f"v{n}", duration_s=seconds, drones=tuple(drones),
                   formation=Formation(leader=0, edges=edges))


def _barrier_peer(i: int, n: int, hub: str, ticks: int, star: bool,
                  rates: multiprocessing.Queue) -> None:
    g = consensus.build_graph(v_formation(n, 1.0))  # who waits for whom, as for a drone
    talk, listen = consensus.talkers(g, i), consensus.listeners(g, i)
    near = talk | listen
    batch_scheduling()  # as a drone
    with ZenohBus("barrier", Endpoints(connect=(hub,))) as bus:
        feed = (bus.tick_feed(keep=lambda j, _flags: j in near) if star
                else bus.state_feed(for_id=i))
        inbox = StateInbox(near, feed=feed)
        bus.declare_alive(i)
        bus.wait_alive(range(n), 60.0)
        warm = min(50, ticks // 10)
        t0 = time.perf_counter()
        sent: list[StateMessage] = []
        for k in range(ticks + 1):
            if k == warm:
                t0 = time.perf_counter()
            msg = StateMessage("barrier", i, k, 0.02 * k, np.zeros(12), np.zeros(4),
                               np.zeros(3), np.zeros(4), 0)
            last = k == ticks  # then wait for the listeners to finish, as a drone does
            to = near if last else recipients(k, 0, talk, listen)
            bus.publish_state(msg, to=None if star else to)
            sent = [*sent[1 - KEEP_SENT:], msg]
            while wait_turn(inbox, k, talk, listen, RESEND_S, last).missing:
                for m in sent:  # (a late joiner missed them)
                    bus.publish_state(m, to=None if star else near)
        rates.put((ticks - warm) / (time.perf_counter() - t0))
        time.sleep(1.0)  # the coordinator may still relay our last state


def bare_barrier(n: int, ticks: int, star: bool) -> float:
    """Lock-step ticks per second of ``n`` processes that only exchange states, directly
    (mesh) or through the launcher's coordinator (star), each waiting for its
    neighbours in ``v_formation(n)``."""
    ctx = multiprocessing.get_context("spawn")  # (a forked Zenoh runtime hangs)
    rates = ctx.Queue()
    hub = free_tcp_endpoint()
    with ZenohBus("barrier", Endpoints(listen=(hub,))) as bus:
        if star:
            bus.subscribe_state_payloads(Coordinator(bus, set(range(n))).put)
        procs = [ctx.Process(target=_barrier_peer, args=(i, n, hub, ticks, star, rates))
                 for i in range(n)]
        for p in procs:
            p.start()
        got = [rates.get(timeout=300) for _ in procs]
        for p in procs:
            p.join(timeout=30)
    return min(got)


def startup(runs: int = 3) -> list[float]:
    """Spawn to first tick [s] of ``runs`` warm launches of the quick start's triangle
    (flown for 2 s): from the launcher's first spawn to the start it sends once every
    drone process has loaded its kernels and said it is alive (``startup_s``)."""
    s = replace(load_scenario("triangle_wind"), duration_s=2.0)
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "s.toml"
        path.write_text(scenario_to_toml(s))
        for k in range(runs):
            run = launch(LaunchOptions(scenario=path, out=Path(tmp) / f"run{k}", plots=False))
            out.append(json.loads((run / "manifest.json").read_text())["startup_s"])
    return out


@contextlib.contextmanager
def stdout_to_stderr() -> Iterator[None]:
    """What this process and its children print meanwhile goes to stderr, so that stdout
    holds the JSON object alone."""
    sys.stdout.flush()
    saved = os.dup(1)
    os.dup2(2, 1)
    try:
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def main(seconds: float, as_json: bool = False, only_shards: bool = False) -> dict:
    """Measure, print the table (or the JSON object), return the figures."""

    def run(say: Callable[[str], None]) -> dict:
        head = {"command": "python bench/distributed.py --seconds "
                           f"{seconds:g}{' --shards' if only_shards else ''} --json",
                "machine": facts(), "seconds": seconds}
        per_drone = {} if only_shards else measure(seconds, say)
        return {**per_drone, **head, "shards": shards(seconds, say)}

    if as_json:
        with stdout_to_stderr():
            result = run(lambda _line: None)
        print(dumps(result))
        return result
    return run(lambda line: print(line, flush=True))


def lockstep_rate(s, out: Path) -> tuple[float, float]:
    """A lock-step launch's ticks per second (the start command to the last drone's
    last state) and its processes' loop CPU per drone and tick [s] (a shard's drones
    each report the loop they share: it counts once)."""
    events = [json.loads(x) for x in (out / "events.jsonl").read_text().splitlines()]
    start = min(e["wall"] for e in events if e["kind"] == "start")
    stop = max(e["wall"] for e in events
               if e["kind"] == "stop" and e.get("drone_id") is not None)
    man = json.loads((out / "manifest.json").read_text())
    firsts = [g[0] for g in man.get("shards") or [[d.id] for d in s.drones]]
    loop = sum(json.loads((out / "drones" / str(i) / "done.json").read_text())["cpu_loop_s"]
               for i in firsts)
    ticks = s.duration_s * s.comm_hz
    return ticks / (stop - start), loop / (ticks * len(s.drones))


def shards(seconds: float, say: Callable[[str], None]) -> list[dict]:
    """Lock-step launches of a V in shards beside one process a drone: a row each."""
    say(f"{'drones':>6} {'processes':>9} {'ticks/s':>9} {'x real time':>12} "
        f"{'loop CPU us per drone-tick':>27}")
    rows = []
    for n, procs in ((24, 24), (24, 2), (100, 4)):
        s = v_formation(n, seconds)
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "s.toml"
            path.write_text(scenario_to_toml(s))
            out = launch(LaunchOptions(scenario=path, out=Path(tmp) / "run", plots=False,
                                       processes=None if procs == n else procs))
            rate, loop = lockstep_rate(s, out)
        rows.append({"drones": n, "processes": procs, "comm_hz": s.comm_hz,
                     "ticks_per_s": rate, "real_time_x": rate / s.comm_hz,
                     "loop_cpu_us_per_drone_tick": loop * 1e6})
        say(f"{n:>6} {procs:>9} {rate:>9.0f} {rate / s.comm_hz:>12.1f} {loop * 1e6:>27.0f}")
    return rows


def measure(seconds: float, say: Callable[[str], None]) -> dict:
    """The start-up times and one lock-step row per case; ``say`` prints the lines."""
    times = startup()
    say(f"warm launch of triangle_wind, 3 drone processes: spawn to first tick "
        f"{min(times):.2f}-{max(times):.2f} s over {len(times)} launches "
        f"({', '.join(f'{t:.2f}' for t in times)})")
    say(f"{'drones':>6} {'topology':>8} {'ticks/s':>9} {'x real time':>12} "
        f"{'in-process x':>13} {'bare barrier ticks/s':>21} {'drone CPU us/tick':>18} "
        f"{'loop us/tick':>13}")
    rows = []
    for n, topology in ((3, "mesh"), (3, "star"), (6, "mesh"), (6, "star"), (12, "mesh"),
                        (12, "star")):
        s = v_formation(n, seconds)
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "s.toml"
            path.write_text(scenario_to_toml(s))
            simulate(replace(s, duration_s=0.1))  # load the machine code first
            t0 = time.perf_counter()
            simulate(s)
            inproc = seconds / (time.perf_counter() - t0)
            out = launch(LaunchOptions(scenario=path, out=Path(tmp) / "run", plots=False,
                                       topology=topology))
            events = [json.loads(x) for x in (out / "events.jsonl").read_text().splitlines()]
            start = min(e["wall"] for e in events if e["kind"] == "start")
            stop = max(e["wall"] for e in events
                       if e["kind"] == "stop" and e.get("drone_id") is not None)
            wall = stop - start
            ticks = seconds * s.comm_hz
            done = [json.loads((out / "drones" / str(d.id) / "done.json").read_text())
                    for d in s.drones]
            cpu = np.mean([(d["cpu_user_s"] + d["cpu_system_s"]) / d["ticks"] for d in done])
            loop = np.mean([d["cpu_loop_s"] / d["ticks"] for d in done])
        bare = bare_barrier(n, int(ticks), topology == "star")
        rows.append({"drones": n, "topology": topology, "comm_hz": s.comm_hz,
                     "ticks_per_s": ticks / wall, "real_time_x": seconds / wall,
                     "in_process_real_time_x": inproc, "bare_barrier_ticks_per_s": bare,
                     "drone_cpu_us_per_tick": cpu * 1e6, "loop_cpu_us_per_tick": loop * 1e6})
        say(f"{n:>6} {topology:>8} {ticks / wall:>9.0f} {seconds / wall:>12.1f} "
            f"{inproc:>13.0f} {bare:>21.0f} {cpu * 1e6:>18.0f} {loop * 1e6:>13.0f}")
    return {"startup_s": times, "lockstep": rows}


if __name__ == "__main__":
    p = argparse.ArgumentParser()
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--shards", action="store_true",
                   help="only the launches in shards (swarm launch --processes)")
    ns = p.parse_args()
    main(ns.seconds, ns.json, ns.shards)
