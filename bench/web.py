"""Benchmark: CPU share of the web view's server while it streams a live swarm.

A child process runs what ``swarm launch scenarios/triangle_wind.toml --web`` runs: a
:class:`web.sources.LiveSource` configured from that scenario (its ids, edges and wind
field, so the wind arrows and grid are drawn) on a bus fed by a synthetic 3-drone
formation at 30 Hz, and :func:`web.app.serve`. This
process connects one browser-less websocket client to it (receiving and discarding every
message, as a browser tab would receive them), or headless Chromium with ``--browser``.
The child reports ``time.process_time()`` over a wall-clock window, minus the CPU time
its publisher thread spends making the drones' messages (the bus callbacks that run on
that thread, as they would on a transport thread, count as server), and the share of
each thread.

Each repeat also measures bare viser, three scene-node updates per batch at the same
pose rate to the same client and no view (``--no-floor`` skips it): the cost of
streaming at that rate at all, which the view cannot go below, under the same load.

Run from the repository root::

    python bench/web.py [--seconds 20] [--repeat 3] [--pose-hz 30] [--no-floor] [--browser]
                        [--no-client]

Target: < 10 % of one core. A benchmark prints figures; it does not fail.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

if not __package__:  # run as a script: bench/web.py would shadow the web package
    _here = Path(__file__).resolve().parent
    sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _here]
    sys.path.insert(0, str(_here.parent))

from swarm.messages import StateMessage

ROOT = Path(__file__).resolve().parent.parent
RADIUS = 4.0  # circle radius [m]
LAP_S = 20.0  # one lap [s]
OFFSETS = np.array([[0.0, 0.0], [-1.5, 1.2], [-1.5, -1.2]])  # heading frame [m]
CHROMIUM_ARGS = ["--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--no-sandbox",
                 "--disable-quic", "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync"]


class _Bus:
    """The two methods the view needs, delivering synchronously."""

    run_id = "bench"

    def __init__(self) -> None:
        self.callbacks: list[Callable[[Any], None]] = []

    def subscribe_states(self, callback: Callable[[Any], None]) -> None:
        self.callbacks.append(callback)

    def watch_alive(self, callback: Callable[[int, bool], None]) -> None:
        for i in range(len(OFFSETS)):
            callback(i, True)

    def publish(self, msg: Any) -> None:
        for cb in self.callbacks:
            cb(msg)


def _publish_forever(bus: _Bus, rate: float, stop: threading.Event, cpu: list[float]) -> None:
    w = 2 * np.pi / LAP_S
    t0 = time.monotonic()
    k = 0
    while not stop.is_set():
        c0 = time.thread_time()  # the drones' side: making the messages
        t = k / rate
        lead = np.array([RADIUS * np.cos(w * t), RADIUS * np.sin(w * t), 2.0])
        psi = w * t + np.pi / 2
        rot = np.array([[np.cos(psi), -np.sin(psi)], [np.sin(psi), np.cos(psi)]])
        msgs = []
        for i, off in enumerate(OFFSETS):
            ref = lead + np.append(rot @ off, 0.0)
            state = np.zeros(12)
            state[0:3] = ref + 0.05 * np.sin(3 * t + i)
            state[8] = psi
            msgs.append(StateMessage("bench", i, k, t, state, np.zeros(4), ref,
                                     np.full(4, 420.0) + np.sin(5 * t + i), 1 if i == 0 else 0))
        cpu[0] += time.thread_time() - c0
        for msg in msgs:  # the server's side: the bus callbacks (LiveSource) on this thread
            bus.publish(msg)
        k += 1
        stop.wait(max(0.0, t0 + k / rate - time.monotonic()))


def _thread_cpu() -> dict[int, float]:
    """CPU seconds of each thread of this process, by native id (Linux; else empty)."""
    out = {}
    tick = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
    try:
        for tid in os.listdir("/proc/self/task"):
            with open(f"/proc/self/task/{tid}/stat") as fh:
                fields = fh.read().rsplit(")", 1)[1].split()
            out[int(tid)] = (int(fields[11]) + int(fields[12])) / tick  # utime + stime
    except OSError:
        return {}
    return out


def _floor_streamer(server: Any, pose_hz: float, stop: threading.Event) -> None:
    """Bare viser: three node updates per batch at pose_hz (what one pose update sends)."""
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


def child(warmup_s: float, seconds: float, rate: float, pose_hz: float, floor: bool) -> None:
    """The server process: print its port, then its CPU figures as one JSON line."""
    import viser

    from swarm.scenario import load_scenario
    from web.app import ViewConfig, live_source, serve

    stop = threading.Event()
    pub_cpu = [0.0]
    bus = _Bus()
    # As `swarm launch scenarios/triangle_wind.toml --web` configures it: that
    # scenario's ids, edges and wind field (the arrows at each drone and the grid).
    source = live_source(bus, load_scenario(ROOT / "scenarios" / "triangle_wind.toml"))
    if floor:
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
        threading.Thread(target=_floor_streamer, args=(server, pose_hz, stop),
                         daemon=True).start()
        view = None
    else:
        threading.Thread(target=_publish_forever, args=(bus, rate, stop, pub_cpu),
                         name="bus (synthetic drones)", daemon=True).start()
        view = serve(source, config=ViewConfig(pose_hz=pose_hz))
        server = view.server
    print(f"PORT {server.get_port()}", flush=True)
    time.sleep(warmup_s)
    t0 = _thread_cpu()
    c0, p0, w0, s0 = time.process_time(), pub_cpu[0], time.monotonic(), source.stats().received
    time.sleep(seconds)
    c1, p1, w1, s1 = time.process_time(), pub_cpu[0], time.monotonic(), source.stats().received
    t1 = _thread_cpu()
    wall = w1 - w0
    loop_ident = getattr(server.get_event_loop(), "_thread_id", None)
    names = {t.native_id: ("viser event loop" if t.ident == loop_ident else t.name)
             for t in threading.enumerate()}
    per_thread: dict[str, float] = {}
    for tid, cpu in t1.items():
        label = names.get(tid, "other")
        per_thread[label] = per_thread.get(label, 0.0) + (cpu - t0.get(tid, 0.0)) / wall
    print(json.dumps({
        "wall_s": wall,
        "process_cpu_share": (c1 - c0) / wall,
        "publisher_cpu_share": (p1 - p0) / wall,
        "server_cpu_share": ((c1 - c0) - (p1 - p0)) / wall,
        "messages_per_s": (s1 - s0) / wall,
        "step_errors": 0 if view is None else view.step_errors,
        "per_thread_cpu_share": per_thread,
    }), flush=True)
    stop.set()
    if view is not None:
        view.close()
    else:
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


def run_once(seconds: float = 20.0, rate: float = 30.0, pose_hz: float = 30.0,
             browser: bool = False, floor: bool = False, warmup_s: float = 8.0,
             client: bool = True) -> dict[str, Any]:
    """One measurement in a fresh server process; returns the child's figures (plus
    ``client_bytes_per_s`` for the websocket client)."""
    proc = subprocess.Popen([sys.executable, __file__, "--child", str(warmup_s), str(seconds),
                             str(rate), str(pose_hz), str(int(floor))],
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    port = None
    for line in proc.stdout:
        if line.startswith("PORT "):
            port = int(line.split()[1])
            break
    if port is None:
        raise RuntimeError("the server process did not start")
    stop, received = threading.Event(), [0]
    pw = page = ws = None
    if not client:
        pass
    elif browser:
        from playwright.sync_api import sync_playwright

        pw = sync_playwright().start()
        b = pw.chromium.launch(executable_path="/usr/bin/chromium", headless=True,
                               args=CHROMIUM_ARGS)
        page = b.new_page()
        page.goto(f"http://127.0.0.1:{port}/")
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
    proc.wait(timeout=30)
    return result


def _report(label: str, r: dict[str, Any]) -> None:
    threads = ", ".join(f"{name} {100 * share:.1f} %" for name, share in
                        sorted(r["per_thread_cpu_share"].items(), key=lambda kv: -kv[1])
                        if share >= 0.002)
    extra = (f", out {r['client_bytes_per_s'] / 1024:.0f} KiB/s"
             if "client_bytes_per_s" in r else "")
    print(f"  {label}: {100 * r['server_cpu_share']:5.1f} % of one core over "
          f"{r['wall_s']:.0f} s (publisher {100 * r['publisher_cpu_share']:.1f} % excluded; "
          f"{threads}){extra}; update errors {r['step_errors']}")


def main(seconds: float = 20.0, rate: float = 30.0, pose_hz: float = 30.0,
         browser: bool = False, floor: bool = True, repeat: int = 1, client: bool = True
         ) -> list[dict[str, Any]]:
    """Run the benchmark ``repeat`` times and print the figures.

    Each repeat measures the view and then (unless ``floor`` is False) bare viser at the
    same rate, each in a fresh process, so the two are compared under the same load:
    this box's figures move by a third from minute to minute.

    Args:
        seconds: the measured window [s].
        rate: the drones' publishing rate [Hz].
        pose_hz: the view's pose update rate [Hz] (``ViewConfig.pose_hz``).
        browser: connect headless Chromium instead of a bare websocket client.
        floor: measure bare viser beside the view.
        repeat: measurements of each (medians are printed too).
        client: connect a client at all (False: the cost with nobody watching).

    Returns:
        The view's figures, one dict per repeat.
    """
    who = ("no client" if not client else "headless chromium" if browser
           else "1 websocket client")
    print(f"web view server (triangle_wind: 3 drones, wind arrows and grid), poses at "
          f"{pose_hz:g} Hz, drones publishing at {rate:g} Hz, {who}; bare viser = three "
          "node updates per batch at the same rate:")
    views, floors = [], []
    for _ in range(repeat):
        views.append(run_once(seconds, rate, pose_hz, browser, False, client=client))
        _report("view      ", views[-1])
        if floor:
            floors.append(run_once(seconds, rate, pose_hz, browser, True, client=client))
            _report("bare viser", floors[-1])
    med = statistics.median(r["server_cpu_share"] for r in views)
    line = f"  median: view {100 * med:.1f} % (target < 10 %)"
    if floors:
        fmed = statistics.median(r["server_cpu_share"] for r in floors)
        line += f", bare viser {100 * fmed:.1f} %, view - bare viser {100 * (med - fmed):.1f} %"
    print(line)
    try:
        load = os.getloadavg()[0]
        print(f"  load average {load:.2f} on {os.cpu_count()} cores")
    except OSError:
        pass
    return views


if __name__ == "__main__":
    if len(sys.argv) == 7 and sys.argv[1] == "--child":
        child(*(float(a) for a in sys.argv[2:6]), floor=bool(int(sys.argv[6])))
    else:
        parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
        parser.add_argument("--seconds", type=float, default=20.0, help="window [s]")
        parser.add_argument("--rate", type=float, default=30.0, help="publish rate [Hz]")
        parser.add_argument("--pose-hz", type=float, default=30.0, help="view pose rate [Hz]")
        parser.add_argument("--repeat", type=int, default=1, help="measurements")
        parser.add_argument("--no-floor", action="store_true", help="skip bare viser")
        parser.add_argument("--browser", action="store_true", help="use headless chromium")
        parser.add_argument("--no-client", action="store_true", help="nobody connects")
        ns = parser.parse_args()
        main(ns.seconds, ns.rate, ns.pose_hz, ns.browser, not ns.no_floor, ns.repeat,
             client=not ns.no_client)
