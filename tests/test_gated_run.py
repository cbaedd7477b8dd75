"""``swarm run --web``: the in-process run under the cockpit's gate
(:mod:`swarm.link.gated_run`). Held, stepped, steered and acted on live, it equals the
in-process engine flying the same actions and setpoints; the command serves the view,
writes the run directory, and replays with ``swarm run --events``."""

from __future__ import annotations

import re
import signal
import subprocess
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from swarm import actions
from swarm.analysis.rundir import read_run
from swarm.engine.sim import simulate
from swarm.link.cockpit import RunControl
from swarm.link.gated_run import GatedRun
from swarm.link.messages import SteerMessage
from swarm.link.transport import InProcessHub
from swarm.scenario import load_scenario, scenario_to_toml
from swarm.setpoints import SetpointKind

ROOT = Path(__file__).resolve().parents[1]


def _scenario(tmp: Path, seconds: float):
    """triangle_wind, shorter and exchanging at 25 Hz (not a shipped file)."""
    s = replace(load_scenario(ROOT / "scenarios" / "triangle_wind.toml"), duration_s=seconds,
                comm_hz=25.0)
    path = tmp / "scenario.toml"
    path.write_text(scenario_to_toml(s))
    return s, path


def _poll(cond, deadline_s: float, what: str) -> None:
    end = time.monotonic() + deadline_s
    while not cond():
        if time.monotonic() > end:
            raise AssertionError(f"timed out after {deadline_s} s waiting for {what}")
        time.sleep(0.01)  # polling interval, not synchronisation


class _Said:
    """An event log in memory (RunControl logs its actions there)."""

    def __init__(self) -> None:
        self.events: list[dict] = []

    def add(self, **ev: object) -> dict:
        self.events.append(ev)
        return ev


def test_held_stepped_steered_and_acted_on_it_equals_the_engine(tmp_path: Path) -> None:
    s, _ = _scenario(tmp_path, 6.0)
    hub = InProcessHub()
    bus = hub.bus("gated")  # (the view's side: the cockpit and the steering target)
    gone: list[int] = []
    bus.watch_alive(lambda i, up: None if up else gone.append(i))
    flight = GatedRun(s, hub, "gated")
    control = RunControl(s, bus, "gated", flight.ticks, _Said(), speed=None, paused=True)
    stop, got = threading.Event(), []
    runner = threading.Thread(target=lambda: got.append(flight.fly(stop)), daemon=True)
    control.begin()
    runner.start()
    try:
        _poll(lambda: flight.tick == 1, 60.0, "the first tick")  # (held at gate 0)
        t_end = time.monotonic() + 0.3
        while time.monotonic() < t_end:  # paused, it stays
            assert flight.tick == 1
        control.step(5)
        _poll(lambda: flight.tick == 6, 10.0, "five steps")
        lead = s.formation.leader
        bus.publish_steer(SteerMessage("gated", lead, SetpointKind.POSITION, (1.0, -1.5, 2.0)))
        bus.publish_steer(SteerMessage("gated", 7, SetpointKind.POSITION, (0.0, 0.0, 1.0)))
        control.act(lambda sc, k: actions.gust(sc, k, (-3.0, 0.0, 1.0), 0.0, 4.0))
        control.act(lambda sc, k: actions.shape(
            sc, k, actions.named_shape("line", 3, sc.leader_index, 2.0), 1.0))
        control.resume()
        _poll(lambda: flight.tick > 60, 60.0, "the flight to go on")
        control.act(lambda sc, k: actions.lose(k, sc.drone_ids[-1]))
        runner.join(120.0)
    finally:
        stop.set()
        control.close()
    result = got[0]
    assert gone == [s.drone_ids[-1]]  # (its token went with it; the others' stay)
    flight.close()
    applied = result.steering.applied
    assert [(sp.tick, sp.drone_id) for sp in applied] == [(6, lead)]  # (7: not steerable)
    assert [a.kind for a in control.actions] == ["gust", "shape", "lose"]
    assert control.actions[0].tick == 6  # (the tick after the highest gate sent)
    ref = simulate(actions.amend(s, control.actions), steering=applied)
    assert np.nanmax(np.abs(result.logs.state - ref.logs.state)) <= 1e-9
    assert np.array_equal(np.isnan(result.logs.state), np.isnan(ref.logs.state))
    assert result.scenario == actions.amend(s, control.actions)


def test_the_gate_thread_ends_quietly_when_the_bus_closes_under_it(monkeypatch) -> None:
    s = load_scenario(ROOT / "scenarios" / "triangle_wind.toml")
    bus = InProcessHub().bus("gated")
    raised: list[BaseException | None] = []
    monkeypatch.setattr(threading, "excepthook", lambda a: raised.append(a.exc_value))
    control = RunControl(s, bus, "gated", lambda: {}, _Said(), speed=None)
    control.begin()
    thread = control._thread
    assert thread is not None
    bus.close()  # (a launch's teardown after a failure: the bus goes before the cockpit)
    _poll(lambda: not thread.is_alive(), 10.0, "the gate thread to end")
    assert raised == []
    control.close()  # (and closing it afterwards says nothing either)
    with pytest.raises(ValueError, match="the run is over"):
        control.act(lambda sc, k: actions.lose(k, sc.drone_ids[-1]))


def _start(args: list[str]) -> tuple[subprocess.Popen, list[str]]:
    proc = subprocess.Popen([sys.executable, "-m", "swarm.cli", "run", *args], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    return proc, []


def _read_until(proc: subprocess.Popen, lines: list[str], pattern: str) -> re.Match:
    assert proc.stdout is not None
    timer = threading.Timer(300.0, proc.kill)  # (a cold cache compiles first)
    timer.start()
    try:
        for line in proc.stdout:
            lines.append(line)
            if m := re.search(pattern, line):
                return m
    finally:
        timer.cancel()
    raise AssertionError(f"no {pattern!r} in:\n{''.join(lines)}")


@pytest.mark.network  # the view serves on loopback
def test_swarm_run_web_serves_writes_and_replays(tmp_path: Path) -> None:
    s, path = _scenario(tmp_path, 3.0)
    proc, lines = _start([str(path), "--web", "--speed", "max", "--out", str(tmp_path / "run"),
                          "--no-plots"])
    try:
        url = _read_until(proc, lines, r"live view of run \S+: (http://127\.0\.0\.1:\d+/)")
        _read_until(proc, lines, r"the run is over; the view stays up until Ctrl-C")
        import urllib.request

        with urllib.request.urlopen(url[1], timeout=10) as page:  # still served
            assert page.status == 200
        proc.send_signal(signal.SIGINT)
        assert proc.wait(30) == 0, "".join(lines)
    finally:
        if proc.poll() is None:
            proc.kill()
    run = read_run(tmp_path / "run")
    assert load_scenario(tmp_path / "run" / "scenario.toml").duration_s == pytest.approx(3.0)
    ref = simulate(s)
    assert np.nanmax(np.abs(run.arrays["state"] - ref.logs.state)) <= 1e-9
    again = subprocess.run([sys.executable, "-m", "swarm.cli", "run", str(path), "--events",
                            str(tmp_path / "run"), "--out", str(tmp_path / "again"),
                            "--no-plots"], cwd=ROOT, capture_output=True, text=True)
    assert again.returncode == 0, again.stderr
    assert np.nanmax(np.abs(read_run(tmp_path / "again").arrays["state"]
                            - run.arrays["state"])) <= 1e-9


@pytest.mark.network  # the view serves on loopback
def test_swarm_run_web_interrupted_writes_what_was_flown(tmp_path: Path) -> None:
    """Paused at the start and stopped with Ctrl-C: a run directory of what was flown
    (the first exchange), not a traceback."""
    s, path = _scenario(tmp_path, 3.0)
    proc, lines = _start([str(path), "--web", "--paused", "--out", str(tmp_path / "run"),
                          "--no-plots"])
    try:
        _read_until(proc, lines, r"paused at t = 0\.04 s: Resume in the view flies on")
        proc.send_signal(signal.SIGINT)
        _read_until(proc, lines, r"interrupted: writing what was flown")
        assert proc.wait(60) == 0, "".join(lines)
    finally:
        if proc.poll() is None:
            proc.kill()
    run = read_run(tmp_path / "run")
    flown = load_scenario(tmp_path / "run" / "scenario.toml").duration_s
    assert 0 < flown <= 1.0 / s.comm_hz + 1e-12
    assert np.isfinite(run.arrays["state"]).all()
