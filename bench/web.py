"""Benchmark: CPU share of the web view's server while it streams a live swarm.

The real path, as ``swarm launch scenarios/triangle_wind.toml --web`` runs it: a child
process runs :func:`swarm.link.launch.launch` in real time with the ``--web`` callback
(:func:`web.app.live_on_bus`), so three ``agents.drone`` processes fly the scenario and
publish their states over Zenoh on loopback, and the launcher's own bus delivers them
(3 x ``comm_hz``, 50 Hz by default) to the live view, which decodes them and streams the
scene to its clients. This process connects one browser-less websocket client to it
(receiving and discarding every message, as a browser tab would receive them), or
headless Chromium with ``--browser``. The child reports ``time.process_time()`` over a
wall-clock window once the drones are flying, and the share of each thread (Python
threads by name, Zenoh's native threads by their kernel name).

Each repeat also measures, in fresh processes under the same load:

* the launcher alone: the same launch without the view (``--no-launcher`` skips it): the
  launcher's own work, which the ``--web`` process does anyway;
* bare viser (``--no-floor`` skips it): three scene-node updates per batch at the same
  pose rate to the same client and no view: the cost of streaming at that rate at all,
  which the view cannot go below.

Run from the repository root::

    python bench/web.py [--seconds 20] [--repeat 3] [--rate 50] [--pose-hz 30] [--scenario S]
                        [--no-floor] [--no-launcher] [--browser] [--no-client] [--json]

Target: < 10 % of one core for the view. ``--json`` prints the same figures as one
strict JSON object instead (the machine's facts and the arguments beside them; each key
names its unit). A benchmark prints figures; it does not fail.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from machine import facts

if not __package__:  # run as a script: bench/web.py would shadow the web package
    _here = Path(__file__).resolve().parent
    sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _here]
    sys.path.insert(0, str(_here.parent))

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = "triangle_wind"  # (--scenario: chain12_corners has 12 drones)
START_DEADLINE_S = 180.0  # for the drones to come alive and fly, on a loaded box [s]
CHROMIUM_ARGS = ["--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--no-sandbox",
                 "--disable-quic", "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync"]
MODES = ("view", "launcher", "floor")  # what a child process runs
TARGET_CPU_FRACTION = 0.10  # the view's CPU, of one core


def _thread_cpu() -> dict[int, tuple[str, float]]:
    """``{native id: (kernel name, CPU seconds)}`` of this process's threads (Linux; else
    empty)."""
    out = {}
    tick = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
    try:
        for tid in os.listdir("/proc/self/task"):
            with open(f"/proc/self/task/{tid}/stat") as fh:
                head, rest = fh.read().rsplit(")", 1)
            fields = rest.split()
            name = head.split("(", 1)[1]
            out[int(tid)] = (name, (int(fields[11]) + int(fields[12])) / tick)  # utime + stime
    except OSError:
        return {}
    return out


def _per_thread_share(t0: dict[int, tuple[str, float]], t1: dict[int, tuple[str, float]],
                      wall: float, loop_ident: int | None) -> dict[str, float]:
    names = {t.native_id: ("viser event loop" if t.ident == loop_ident else t.name)
             for t in threading.enumerate()}
    share: dict[str, float] = {}
    for tid, (kernel_name, cpu) in t1.items():
        label = names.get(tid) or f"{kernel_name} (native)"
        share[label] = share.get(label, 0.0) + (cpu - t0.get(tid, ("", 0.0))[1]) / wall
    return share


def _measure(warmup_s: float, seconds: float, extra: dict[str, Any] | None = None,
             received: Any = None, loop_ident: int | None = None) -> None:
    """Wait ``warmup_s``, then print this process's CPU figures over ``seconds`` as one
    JSON line."""
    time.sleep(warmup_s)
    t0 = _thread_cpu()
    c0, w0 = time.process_time(), time.monotonic()
    s0 = received() if received else 0
    time.sleep(seconds)
    c1, w1 = time.process_time(), time.monotonic()
    s1 = received() if received else 0
    t1 = _thread_cpu()
    wall = w1 - w0
    print(json.dumps({
        "wall_s": wall,
        "server_cpu_share": (c1 - c0) / wall,
        "messages_per_s": (s1 - s0) / wall,
        "per_thread_cpu_share": _per_thread_share(t0, t1, wall, loop_ident),
        **(extra or {}),
    }), flush=True)


def _flight_scenario(folder: Path, rate: float | None, seconds: float,
                     scenario: str = SCENARIO) -> Path:
    """``scenario`` (a file or a shipped name; default triangle_wind), long enough for
    the measurement (the run is stopped after it) and at ``rate`` [Hz] of exchange if
    given; written to ``folder``."""
    from swarm.scenario import load_scenario, scenario_to_toml

    s = load_scenario(scenario)
    duration = float(max(s.duration_s, round(START_DEADLINE_S + 2 * seconds + 120.0)))
    s = replace(s, duration_s=duration, comm_hz=float(rate) if rate else s.comm_hz)
    path = folder / f"{s.name}.toml"
    path.write_text(scenario_to_toml(s))
    return path


def child_launch(with_view: bool, warmup_s: float, seconds: float, rate: float | None,
                 pose_hz: float, scenario: str = SCENARIO) -> None:
    """``swarm launch triangle_wind --web`` (or without the view), in real time; print
    the view's port, then the CPU figures once the drones have flown ``warmup_s``; then
    stop the run as Ctrl-C would."""
    from swarm.link.launch import LaunchOptions, launch
    from web.app import live_on_bus
    from web.scene import ViewConfig

    web = (live_on_bus("127.0.0.1", 0, config=ViewConfig(pose_hz=pose_hz),
                       announce=lambda _line: None) if with_view else None)
    views: list[Any] = []

    def on_bus(bus: Any, scenario: Any, run_id: str, control: Any = None,
               monitor: bool = False) -> None:
        ids = set(scenario.drone_ids)
        alive: set[int] = set()
        bus.watch_alive(lambda i, up: alive.add(i) if up else alive.discard(i))
        view = web(bus, scenario, run_id, control, monitor) if web is not None else None
        if view is not None:
            views.append(view)
        print(f"PORT {view.port if view is not None else 0}", flush=True)

        def measure() -> None:
            end = time.monotonic() + START_DEADLINE_S
            src = view.layers[0].source if view is not None else None
            while time.monotonic() < end:  # the drones up and (with a view) heard
                if ids <= alive and (src is None or src.stats().received > 0):
                    break
                time.sleep(0.1)
            else:
                print(json.dumps({"error": f"drones not flying after {START_DEADLINE_S} s"}),
                      flush=True)
                os.kill(os.getpid(), signal.SIGINT)
                return
            _measure(warmup_s, seconds,
                     {"step_errors": view.step_errors if view is not None else 0},
                     (lambda: src.stats().received) if src is not None else None,
                     getattr(view.server.get_event_loop(), "_thread_id", None)
                     if view is not None else None)
            os.kill(os.getpid(), signal.SIGINT)  # as Ctrl-C: the launcher stops the drones

        threading.Thread(target=measure, name="bench measurement", daemon=True).start()

    with tempfile.TemporaryDirectory(prefix="bench-web-") as tmp:
        # (with the view, the cockpit's gate too, as swarm launch --web flies)
        opts = LaunchOptions(scenario=_flight_scenario(Path(tmp), rate, seconds, scenario),
                             out=Path(tmp) / "run", realtime=True, plots=False,
                             on_bus=on_bus, cockpit=with_view)
        launch(opts)  # (its own lines go to stdout too: the parent reads only its own)
    for view in views:
        view.close()


def child_floor(warmup_s: float, seconds: float, pose_hz: float) -> None:
    """Bare viser: three node updates per batch at ``pose_hz`` (what one pose update
    sends), no view, no bus."""
    import viser

    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    stop = threading.Event()

    def stream() -> None:
        nodes = [server.scene.add_batched_meshes_simple(
            f"/floor{i}", np.random.rand(12, 3).astype(np.float32),
            np.array([[0, 1, 2]], dtype=np.uint32), np.tile([1.0, 0, 0, 0], (6, 1)),
            np.zeros((6, 3))) for i in range(3)]
        k, t0 = 0, time.monotonic()
        while not stop.is_set():
            with server.atomic():
                for node in nodes:
                    node.batched_positions = np.random.rand(6, 3).astype(np.float32)
            k += 1
            stop.wait(max(0.0, t0 + k / pose_hz - time.monotonic()))

    threading.Thread(target=stream, name="bare viser", daemon=True).start()
    print(f"PORT {server.get_port()}", flush=True)
    _measure(warmup_s, seconds, {"step_errors": 0}, None,
             getattr(server.get_event_loop(), "_thread_id", None))
    stop.set()
    server.stop()


def _ws_client(port: int, stop: threading.Event, received: list[int]) -> None:
    import viser
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    with connect(f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"],
                 max_size=None, compression=None) as ws:
        while not stop.is_set():
            try:
                msg = ws.recv(timeout=0.5)
            except TimeoutError:
                continue
            except ConnectionClosed:
                return
            received[0] += len(msg)


def run_once(mode: str, seconds: float = 20.0, rate: float | None = None,
             pose_hz: float = 30.0, browser: bool = False, warmup_s: float = 8.0,
             client: bool = True, scenario: str = SCENARIO) -> dict[str, Any]:
    """One measurement in a fresh server process (``mode`` one of :data:`MODES`); returns
    the child's figures (plus ``client_bytes_per_s`` for the websocket client)."""
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", mode, str(warmup_s),
           str(seconds), str(rate or 0), str(pose_hz), scenario]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    watchdog = threading.Timer(START_DEADLINE_S + warmup_s + seconds + 120.0, proc.kill)
    watchdog.start()
    port = None
    for line in proc.stdout:
        if line.startswith("PORT "):
            port = int(line.split()[1])
            break
    if port is None:
        watchdog.cancel()
        raise RuntimeError(f"the {mode} process did not start (exit {proc.wait()})")
    stop, received = threading.Event(), [0]
    pw = ws = None
    if client and port:
        if browser:
            from playwright.sync_api import sync_playwright

            pw = sync_playwright().start()
            b = pw.chromium.launch(executable_path="/usr/bin/chromium", headless=True,
                                   args=CHROMIUM_ARGS)
            b.new_page().goto(f"http://127.0.0.1:{port}/")
        else:
            ws = threading.Thread(target=_ws_client, args=(port, stop, received), daemon=True)
            ws.start()
    t0 = time.monotonic()
    result: dict[str, Any] = {}
    for line in proc.stdout:
        if line.startswith("{"):
            result = json.loads(line)
            break
    wall = time.monotonic() - t0
    stop.set()
    if ws is not None:
        ws.join(timeout=2)
        result["client_bytes_per_s"] = received[0] / wall
    if pw is not None:
        pw.stop()
    try:
        proc.communicate(timeout=90)  # (read to the end: a child on a full pipe never exits)
    finally:
        watchdog.cancel()
        if proc.poll() is None:
            proc.kill()
    if "error" in result or "server_cpu_share" not in result:
        raise RuntimeError(f"the {mode} process gave no figures: {result}")
    return result


def _report(label: str, r: dict[str, Any]) -> None:
    threads = ", ".join(f"{name} {100 * share:.1f} %" for name, share in
                        sorted(r["per_thread_cpu_share"].items(), key=lambda kv: -kv[1])
                        if share >= 0.002)
    extra = (f", out {r['client_bytes_per_s'] / 1024:.0f} KiB/s"
             if "client_bytes_per_s" in r else "")
    rx = f", states in {r['messages_per_s']:.0f}/s" if r.get("messages_per_s") else ""
    print(f"  {label}: {100 * r['server_cpu_share']:5.1f} % of one core over "
          f"{r['wall_s']:.0f} s ({threads}){rx}{extra}; update errors {r['step_errors']}")


def _figures(r: dict[str, Any]) -> dict[str, Any]:
    """One measurement as the JSON object names it (each key with its unit)."""
    out = {"wall_s": r["wall_s"], "cpu_fraction_of_one_core": r["server_cpu_share"],
           "states_per_s": r["messages_per_s"], "step_errors": r["step_errors"],
           "per_thread_cpu_fraction_of_one_core": r["per_thread_cpu_share"]}
    if "client_bytes_per_s" in r:
        out["client_bytes_per_s"] = r["client_bytes_per_s"]
    return out


def main(seconds: float = 20.0, rate: float | None = None, pose_hz: float = 30.0,
         browser: bool = False, floor: bool = True, repeat: int = 1, client: bool = True,
         launcher: bool = True, as_json: bool = False,
         scenario: str = SCENARIO) -> list[dict[str, Any]]:
    """Run the benchmark ``repeat`` times and print the figures (or, with ``as_json``,
    one JSON object).

    Each repeat measures the ``--web`` launch, then (unless switched off) the launcher
    alone and bare viser at the same pose rate, each in a fresh process, so they are
    compared under the same load: this box's figures move by a third from minute to
    minute.

    Args:
        seconds: the measured window [s].
        rate: the drones' exchange rate ``comm_hz`` [Hz] (None: the scenario's, 50).
        pose_hz: the view's pose update rate [Hz] (``ViewConfig.pose_hz``).
        browser: connect headless Chromium instead of a bare websocket client.
        floor: measure bare viser beside the view.
        repeat: measurements of each (medians are printed too).
        client: connect a client at all (False: the cost with nobody watching).
        launcher: measure the launch without the view beside it.
        as_json: print one strict JSON object instead of the lines.

    Returns:
        The view's figures, one dict per repeat.
    """
    say = (lambda _line: None) if as_json else print
    report = (lambda _label, _r: None) if as_json else _report
    who = ("no client" if not client else "headless chromium" if browser
           else "1 websocket client")
    from swarm.scenario import load_scenario

    n = len(load_scenario(scenario).drones)
    say(f"swarm launch {scenario} --web ({n} drone processes over Zenoh on loopback, "
        f"real time, states at {rate or 50:g} Hz each), poses at {pose_hz:g} Hz, {who}; "
        "launcher alone = the same launch without the view; bare viser = three node "
        "updates per batch at the same rate:")
    views, bases, floors = [], [], []
    for _ in range(repeat):
        views.append(run_once("view", seconds, rate, pose_hz, browser, client=client,
                              scenario=scenario))
        report("view (launch --web)", views[-1])
        if launcher:
            bases.append(run_once("launcher", seconds, rate, pose_hz, browser, client=client,
                                  scenario=scenario))
            report("launcher alone     ", bases[-1])
        if floor:
            floors.append(run_once("floor", seconds, rate, pose_hz, browser, client=client))
            report("bare viser         ", floors[-1])
    med = statistics.median(r["server_cpu_share"] for r in views)
    line = f"  median: launch --web {100 * med:.1f} %"
    medians: dict[str, float] = {"launch_web_cpu_fraction_of_one_core": med}
    if bases:
        bmed = statistics.median(r["server_cpu_share"] for r in bases)
        line += (f", launcher alone {100 * bmed:.1f} %, the view {100 * (med - bmed):.1f} % "
                 f"(target < {100 * TARGET_CPU_FRACTION:g} %)")
        medians["launcher_alone_cpu_fraction_of_one_core"] = bmed
        medians["view_cpu_fraction_of_one_core"] = med - bmed
    if floors:
        fmed = statistics.median(r["server_cpu_share"] for r in floors)
        line += f", bare viser {100 * fmed:.1f} %"
        medians["bare_viser_cpu_fraction_of_one_core"] = fmed
    say(line)
    try:
        load = os.getloadavg()[0]
        say(f"  load average {load:.2f} on {os.cpu_count()} cores")
    except OSError:
        pass
    if as_json:
        args = [f"--seconds {seconds:g}", f"--repeat {repeat}", f"--pose-hz {pose_hz:g}",
                *([f"--rate {rate:g}"] if rate else []), *(["--browser"] if browser else []),
                *([] if floor else ["--no-floor"]), *([] if launcher else ["--no-launcher"]),
                *([] if client else ["--no-client"]),
                *([] if scenario == SCENARIO else [f"--scenario {scenario}"])]
        result = {"command": f"python bench/web.py {' '.join(args)} --json",
                  "machine": facts(), "seconds": seconds, "repeat": repeat,
                  "scenario": scenario, "drones": n, "comm_hz": rate or 50.0,
                  "pose_hz": pose_hz,
                  "client": who,
                  "target_view_cpu_fraction_of_one_core": TARGET_CPU_FRACTION,
                  "median": medians,
                  "repeats": [{"launch_web": _figures(views[k]),
                               **({"launcher_alone": _figures(bases[k])} if bases else {}),
                               **({"bare_viser": _figures(floors[k])} if floors else {})}
                              for k in range(repeat)]}
        print(json.dumps(result, indent=2, allow_nan=False))
    return views


if __name__ == "__main__":
    if len(sys.argv) == 8 and sys.argv[1] == "--child":
        # The child ends its launch as Ctrl-C does (a SIGINT to itself): a bench started
        # in the background of a shell (``... &``) inherits SIGINT ignored, and Python
        # then never raises KeyboardInterrupt, so the launch would run on to its end.
        signal.signal(signal.SIGINT, signal.default_int_handler)
        mode, warm, secs, hz, pose = sys.argv[2], *(float(a) for a in sys.argv[3:7])
        if mode == "floor":
            child_floor(warm, secs, pose)
        else:
            child_launch(mode == "view", warm, secs, hz or None, pose, sys.argv[7])
    else:
        parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
        parser.add_argument("--seconds", type=float, default=20.0, help="window [s]")
        parser.add_argument("--rate", type=float, default=None,
                            help="the drones' state rate comm_hz [Hz] (default: 50)")
        parser.add_argument("--pose-hz", type=float, default=30.0, help="view pose rate [Hz]")
        parser.add_argument("--repeat", type=int, default=1, help="measurements")
        parser.add_argument("--no-floor", action="store_true", help="skip bare viser")
        parser.add_argument("--no-launcher", action="store_true",
                            help="skip the launch without the view")
        parser.add_argument("--browser", action="store_true", help="use headless chromium")
        parser.add_argument("--no-client", action="store_true", help="nobody connects")
        parser.add_argument("--json", action="store_true", help="print one JSON object")
        parser.add_argument("--scenario", default=SCENARIO,
                            help="what flies (default triangle_wind; chain12_corners: 12 "
                                 "drones)")
        ns = parser.parse_args()
        main(ns.seconds, ns.rate, ns.pose_hz, ns.browser, not ns.no_floor, ns.repeat,
             client=not ns.no_client, launcher=not ns.no_launcher, as_json=ns.json,
             scenario=ns.scenario)
