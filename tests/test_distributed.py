"""The distributed engine on real processes and real Zenoh sockets (loopback only).

Each test starts ``swarm launch`` as a subprocess (which starts one process per drone),
polls with deadlines (never a fixed sleep), and reads the run directory it leaves.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from swarm import setpoints
from swarm.analysis import rundir
from swarm.analysis.rundir import read_run
from swarm.engine.sim import simulate
from swarm.link.messages import (
    SCHEMA_VERSION,
    StateMessage,
    SteerMessage,
    encode_state,
    encode_steer,
)
from swarm.link.transport import MONITOR_HZ, Endpoints, ZenohBus, state_key, steer_key
from swarm.scenario import (
    ShapeChange,
    load_scenario,
    scenario_path,
    scenario_to_toml,
    shipped_scenarios,
)
from swarm.setpoints import Setpoint, SetpointKind

ROOT = Path(__file__).resolve().parent.parent
pytestmark = [pytest.mark.slow, pytest.mark.network]  # processes over Zenoh


def scenario_file(tmp: Path, seconds: float, **changes) -> Path:
    s = load_scenario(ROOT / "scenarios" / "triangle_wind.toml")
    s = replace(s, duration_s=seconds, **changes)
    path = tmp / "scenario.toml"
    path.write_text(scenario_to_toml(s))
    return path


def _interruptible() -> None:
    """Ctrl-C as a terminal delivers it: a test run started as a shell's background job
    (``python -m pytest &``) inherits SIGINT ignored, and Python then never raises
    KeyboardInterrupt, so the tests that press Ctrl-C would wait out the whole flight."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _ignoring_sigint() -> None:
    """As a shell starts a background job with job control off: SIGINT ignored."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


class Launch:
    """A ``swarm launch`` subprocess, with what it printed."""

    def __init__(self, scenario: Path, out: Path, *args: str,
                 ignore_sigint: bool = False) -> None:
        self.out = out
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "swarm.cli", "launch", str(scenario), "--out", str(out),
             "--no-plots", *args], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            text=True, preexec_fn=_ignoring_sigint if ignore_sigint else _interruptible)
        seen = []  # (a cold cache's compile lines come first)
        while not (m := re.search(r"run (\S+): \d+ drones in \d+ processes, hub (\S+),",
                                  line := self.proc.stdout.readline())) and line:
            seen.append(line)
        assert m, f"no 'run ...' line, only: {seen!r}"
        self.run_id, self.hub = m.group(1), m.group(2)

    def finish(self, timeout: float = 120.0) -> str:
        out, _ = self.proc.communicate(timeout=timeout)
        assert self.proc.returncode == 0, out
        return out

    def pid(self, drone_id: int, deadline_s: float = 60.0) -> int:
        path = self.out / "drones" / str(drone_id) / "pid"
        wait_until(path.exists, deadline_s, f"pid file of drone {drone_id}")
        return int(path.read_text())

    def logged_rows(self, drone_id: int) -> int:
        path = self.out / "drones" / str(drone_id) / "state.npy"
        try:
            x = np.load(path, mmap_mode="r")[:, 0, 0]
        except (OSError, ValueError, EOFError):  # not written yet
            return 0
        return int(np.isfinite(x).sum())


def wait_until(cond, deadline_s: float, what: str) -> None:
    end = time.monotonic() + deadline_s
    while not cond():
        if time.monotonic() > end:
            raise AssertionError(f"timed out after {deadline_s} s waiting for {what}")
        time.sleep(0.01)  # polling interval, not synchronisation


def events(out: Path) -> list[dict]:
    return [json.loads(x) for x in (out / "events.jsonl").read_text().splitlines() if x]


def _launch_shipped(name: str, tmp_path: Path):
    """``swarm launch NAME`` from another folder, and ``swarm run``'s result beside it:
    the same positions to 1e-9 m, and the same drones lost; (run, reference, run dir)."""
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "swarm.cli", "launch", name, "--out", str(out),
                           "--no-plots"], cwd=tmp_path, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    run, ref = read_run(out), simulate(load_scenario(scenario_path(name)))
    assert run.manifest["status"] == "completed"
    a, b = run.arrays["state"][..., 0:3], ref.logs.state[..., 0:3]
    np.testing.assert_array_equal(np.isnan(a), np.isnan(b))  # (the lost drones' ends)
    assert np.nanmax(np.abs(a - b)) <= 1e-9
    # (honest drones send nothing an inbox refuses: no conflicting tick, none too far on)
    assert run.manifest["refused_states"] == {"conflicting": 0, "too_far_ahead": 0,
                                              "by_drone": {}}
    return run, ref, out


# (reconfigure_swap and replace_lost launch in their own tests below, which check this
# and more)
@pytest.mark.parametrize("name", [n for n in shipped_scenarios()
                                  if n not in ("reconfigure_swap", "replace_lost")])
def test_every_shipped_scenario_launches_in_lock_step_as_it_runs(name, tmp_path):
    """The whole flight, from the name alone (a user's first command), one process per
    drone: the same positions as ``swarm run`` to 1e-9 m."""
    run, ref, _ = _launch_shipped(name, tmp_path)
    assert run.arrays["state"].shape == ref.logs.state.shape
    assert np.max(np.abs(run.arrays["state"][..., 0:3] - ref.logs.state[..., 0:3])) <= 1e-9


def test_a_gust_and_a_push_for_named_drones_launch_as_they_run(tmp_path):
    """gust_only's gust on one follower alone, d(t) on the other: each drone process
    meets only what names it, as swarm run's drones do."""
    s = load_scenario(ROOT / "scenarios" / "gust_only.toml")
    gust = replace(s.wind.gusts[0], drones=(s.drone_ids[1],))
    s = replace(s, wind=replace(s.wind, gusts=(gust,)),
                disturbance=replace(s.disturbance, enabled=True, drones=(s.drone_ids[2],)))
    path = tmp_path / "scenario.toml"
    path.write_text(scenario_to_toml(s))
    Launch(path, tmp_path / "run").finish()
    run, ref = read_run(tmp_path / "run"), simulate(s)
    assert np.max(np.abs(run.arrays["state"][..., 0:3] - ref.logs.state[..., 0:3])) <= 1e-9
    wind = np.abs(ref.logs.wind).max(axis=(0, 2))  # (gust_only: no other wind)
    assert wind[1] > 1.0 and wind[0] == wind[2] == 0.0


def test_a_detour_only_the_leader_flies_launches_as_it_runs(tmp_path):
    s = load_scenario(ROOT / "scenarios" / "leader_detour.toml")
    d = s.leader.detours[0]
    s = replace(s, duration_s=d.start_s + d.duration_s + 1.0)  # out and back
    path = tmp_path / "scenario.toml"
    path.write_text(scenario_to_toml(s))
    Launch(path, tmp_path / "run").finish()
    run, ref = read_run(tmp_path / "run"), simulate(s)
    assert np.max(np.abs(run.arrays["state"][..., 0:3] - ref.logs.state[..., 0:3])) <= 1e-9
    away = np.abs(ref.logs.state[:, 1, 1] - simulate(s, coupling="decentralised").logs.state[
        :, 1, 1]).max()
    assert away > 0.5 * d.offset_m[1]  # (the followers went round it too)


@pytest.mark.parametrize("topology", ["mesh", "star"])
def test_lockstep_equals_the_in_process_engine(tmp_path, topology):
    path = scenario_file(tmp_path, 6.0)
    launch = Launch(path, tmp_path / "run", "--topology", topology)
    text = launch.finish()
    assert "completed" in text
    run = read_run(tmp_path / "run")
    ref = simulate(load_scenario(path))
    assert run.arrays["state"].shape == ref.logs.state.shape
    assert np.max(np.abs(run.arrays["state"][..., 0:3] - ref.logs.state[..., 0:3])) <= 1e-9
    np.testing.assert_allclose(run.arrays["rotor_speed"], ref.logs.rotor_speed, atol=1e-6)
    assert run.manifest["engine"] == "distributed" and run.manifest["status"] == "completed"
    kinds = [e["kind"] for e in run.events]
    assert "drone_lost" not in kinds and kinds.count("start") == 4  # launcher + 3 drones
    # What the launcher heard: in a mesh the monitor keys, at most MONITOR_HZ a drone
    # (and the last); in a star every state its coordinator relayed.
    heard, states = run.manifest["stats"]["received"], sum(
        d["ticks"] + 1 for d in run.manifest["drones"].values())
    if topology == "mesh":
        flying = [e["wall"] for e in run.events
                  if e["kind"] in ("start", "stop") and e.get("source", "").startswith("drone")]
        assert 3 <= heard <= 3 * (MONITOR_HZ * (max(flying) - min(flying)) + 2) < states
    else:
        assert heard >= states


@pytest.mark.parametrize("topology", ["mesh", "star"])
def test_killed_follower_is_dropped_and_the_others_fly_on(tmp_path, topology):
    launch = Launch(scenario_file(tmp_path, 30.0), tmp_path / "run", "--topology", topology)
    pid = launch.pid(2)
    wait_until(lambda: launch.logged_rows(2) >= 300, 60, "drone 2 to fly 3 s")
    killed_at = time.time()  # (before: the others may see the loss before we look)
    os.kill(pid, signal.SIGKILL)
    launch.finish()
    run = read_run(tmp_path / "run")
    lost = [e for e in run.events if e["kind"] == "drone_lost" and e["drone_id"] == 2]
    assert lost, run.events
    delay = min(e["wall"] for e in lost) - killed_at
    assert 0 <= delay < 2.0, delay  # liveliness saw it (a SIGKILL closes the socket)
    assert lost[0]["detection_delay_s"] is not None
    x = run.arrays["state"]
    kept = np.isfinite(x[:, 2, 0])
    assert kept[:300].all() and not kept[-1]  # its data up to the kill is on disk
    assert np.isfinite(x[-1, :2]).all()  # the others flew to the end
    # Drone 1 listened to drone 2 and dropped it; it still tracks its slot behind 0.
    assert any(e["kind"] == "drone_lost" and e["drone_id"] == 2 and e.get("source") == "drone 1"
               for e in run.events)
    slot = x[-1, 0, 0:3] + np.array([-1.3, 0.75, 0.0])
    assert np.linalg.norm(x[-1, 1, 0:3] - slot) < 0.5
    assert any(e["kind"] == "drone_exit" and e["drone_id"] == 2 for e in run.events)


def test_a_crashed_drone_says_so_and_the_others_drop_it_and_fly_on(tmp_path):
    # Drone 2 starts below the ground: it leaves its flight envelope on its first step.
    from swarm.model.envelope import Envelope

    s = load_scenario(ROOT / "scenarios" / "triangle_wind.toml")
    drones = (*s.drones[:2], replace(s.drones[2], initial_position_m=(4.7, -0.75, -1.0)))
    path = scenario_file(tmp_path, 8.0, drones=drones, envelope=Envelope(ground_z_m=-0.5))
    launch = Launch(path, tmp_path / "run")
    text = launch.finish()
    run = read_run(tmp_path / "run")
    assert run.manifest["status"] == "faults"
    (fault,) = run.manifest["faults"]
    assert fault["drone_id"] == 2 and "hit the ground" in fault["why"]
    assert not fault["was_leader"] and fault["taken_over_by"] is None
    assert "lost: drone 2 at t = 0.00 s" in text and "survivors:" in text
    assert any(e["kind"] == "crashed" and e["drone_id"] == 2 for e in run.events)
    assert any(e["kind"] == "drone_lost" and e["drone_id"] == 2 and e.get("source") == "drone 1"
               for e in run.events)  # drone 1 listened to it, and dropped it
    x = run.arrays["state"]
    assert np.isfinite(x[-1, :2]).all() and not np.isfinite(x[-1, 2]).any()
    m = run.metrics["swarm"]
    assert np.isfinite(m["rms_formation_error_m"]) and m["max_formation_error_m"] < 0.5


@pytest.mark.parametrize("edges", [None, ((1, 0), (2, 0))], ids=["triangle", "tree"])
def test_killed_leader_hands_over_to_the_successor(tmp_path, edges):
    # In the tree the followers neither read nor pace each other until the loss; then
    # drone 2 reads drone 1, which must start sending to it.
    base = load_scenario(ROOT / "scenarios" / "triangle_wind.toml").formation
    tree = {} if edges is None else {"formation": replace(base, edges=edges)}
    launch = Launch(scenario_file(tmp_path, 30.0, **tree), tmp_path / "run")
    pid = launch.pid(0)
    # The leader runs ahead of its followers in lock-step; wait until a follower is in.
    wait_until(lambda: launch.logged_rows(1) >= 300, 60, "drone 1 to fly 3 s")
    os.kill(pid, signal.SIGKILL)
    launch.finish()
    run = read_run(tmp_path / "run")
    changes = [e for e in run.events if e["kind"] == "leader_change"]
    assert changes and all(e["drone_id"] == 1 for e in changes)  # the named successor
    assert all(e["replaces"] == 0 for e in changes)
    (fault,) = run.manifest["faults"]
    assert fault["drone_id"] == 0 and fault["was_leader"] and fault["taken_over_by"] == 1
    for ch in changes:  # the switch happens on the tick the loss is seen
        seen = [e for e in run.events if e["kind"] == "drone_lost" and e["drone_id"] == 0
                and e.get("source") == ch.get("source")]
        assert seen and abs(seen[0]["t"] - ch["t"]) < 1.0 / 50 + 1e-9
    # The run records the leader: drone 0, then drone 1 from the first drone's switch on.
    t, lead = run.arrays["t"], run.arrays["leader_id"]
    switch = min(ch["t"] for ch in changes)
    assert (lead[t < switch - 1e-9] == 0).all() and (lead[t >= switch - 1e-9] == 1).all()
    s = load_scenario(tmp_path / "run" / "scenario.toml")
    np.testing.assert_array_equal(rundir.leaders_of(run, s), lead)  # (ids = indices here)
    older = replace(run, arrays={k: v for k, v in run.arrays.items() if k != "leader_id"})
    np.testing.assert_array_equal(rundir.leaders_of(older, s), lead)  # from its events
    x = run.arrays["state"]
    assert np.isfinite(x[-1, 1:]).all()
    # Drone 2 keeps its slot relative to the new leader (offsets relative to each other).
    rel = x[-1, 2, 0:3] - x[-1, 1, 0:3]
    assert np.linalg.norm(rel - np.array([0.0, -1.5, 0.0])) < 0.5
    # The metrics cover the survivors, against the successor: finite, strict JSON.
    text = (tmp_path / "run" / "metrics.json").read_text()
    assert "NaN" not in text and "Infinity" not in text
    m = run.metrics
    assert np.isfinite(m["swarm"]["rms_formation_error_m"])
    assert m["drones"]["2"]["max_formation_error_m"] < 0.5
    # The leader died before the metrics' window (after take-off, 5 s): no figure, null.
    assert m["drones"]["0"]["rms_tracking_error_m"] is None


def test_a_hung_drone_stalls_the_run_which_ends_cleanly_with_the_data(tmp_path):
    launch = Launch(scenario_file(tmp_path, 60.0), tmp_path / "run", "--stall-timeout", "2")
    pid = launch.pid(1)
    wait_until(lambda: launch.logged_rows(1) >= 200, 60, "drone 1 to fly 2 s")
    # A lock-step drone runs as a batch job, Zenoh's threads too (agents.drone.batch_scheduling).
    threads = [int(t) for t in os.listdir(f"/proc/{pid}/task")]
    assert len(threads) > 1 and {os.sched_getscheduler(t) for t in threads} == {os.SCHED_BATCH}
    os.kill(pid, signal.SIGSTOP)
    try:
        text = launch.finish(timeout=90)
    finally:
        if launch.proc.poll() is None:
            launch.proc.kill()
    run = read_run(tmp_path / "run")
    stall = [e for e in run.events if e["kind"] == "stall" and e.get("source") is None]
    assert stall and stall[0]["drone_id"] == 1, run.events
    assert "stall" in text
    assert run.manifest["status"] == "stalled"
    assert np.isfinite(run.arrays["state"][:200, 1, 0]).all()


def test_a_stall_after_every_drone_was_lost_names_the_processes_still_running(tmp_path):
    """The watcher's last resort: no drone alive to blame (all declared lost, as a host
    under load can make them), yet processes still running. It names those, kills them
    and ends the run as stalled (it once raised an IndexError here)."""
    from swarm.analysis.rundir import EventLog
    from swarm.link.launch import LaunchOptions, Recorder, _watch
    from swarm.link.transport import InProcessHub

    path = scenario_file(tmp_path, 1.0)
    s = load_scenario(path)
    procs = {i: subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
             for i in s.drone_ids}
    try:
        opts = LaunchOptions(scenario=path, stall_timeout_s=0.2)
        events = EventLog(tmp_path / "events.jsonl")
        status = _watch(opts, s, InProcessHub().bus("r"), "r", Recorder(), procs,
                        {i: 0.0 for i in s.drone_ids}, events)
        assert status == "stalled"
        (stall,) = [e for e in events.events if e["kind"] == "stall"]
        assert stall["drone_id"] == s.drone_ids[0]
        for p in procs.values():
            assert p.wait(timeout=10) != 0  # killed
    finally:
        for p in procs.values():
            p.kill()


def test_malformed_and_foreign_messages_are_counted_and_dropped(tmp_path):
    launch = Launch(scenario_file(tmp_path, 20.0), tmp_path / "run")
    launch.pid(2)
    good = StateMessage(run_id="someone-else", drone_id=1, tick=3, t=0.06,
                        state=np.zeros(12), disturbance=np.zeros(4), reference=np.zeros(3),
                        rotor_speed=np.zeros(4))
    wrong_version = bytearray(encode_state(replace(good, run_id=launch.run_id)))
    wrong_version[4:6] = (SCHEMA_VERSION + 7).to_bytes(2, "little")
    payloads = [b"garbage", encode_state(replace(good, run_id=launch.run_id))[:40],
                bytes(wrong_version), encode_state(good)]
    with ZenohBus(launch.run_id, Endpoints(connect=(launch.hub,))) as bus:
        wait_until(lambda: launch.logged_rows(1) >= 50, 60, "the run to fly")
        for _ in range(20):
            for p in payloads:
                bus.publish_raw(state_key(launch.run_id, 1, to=(0, 1, 2)), p)
    launch.finish()
    run = read_run(tmp_path / "run")
    assert run.manifest["status"] == "completed"
    stats = [d["bus"] for d in run.manifest["drones"].values()]
    for counter in ("malformed", "wrong_version", "foreign_run"):
        assert sum(s[counter] for s in stats) > 0, counter
    assert np.isfinite(run.arrays["state"][-1]).all()


def test_a_second_process_cannot_claim_a_live_id(tmp_path):
    path = scenario_file(tmp_path, 15.0)
    launch = Launch(path, tmp_path / "run", "--realtime")  # long enough to try, however slow
    launch.pid(1)
    wait_until(lambda: launch.logged_rows(1) >= 1, 60, "drone 1 to be alive and flying")
    p = subprocess.run(
        [sys.executable, "-m", "swarm.cli", "agent", "--scenario", str(path), "--id", "1",
         "--run-id", launch.run_id, "--connect", launch.hub, "--out", str(tmp_path / "x")],
        cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 3, p.stderr
    assert "1" in p.stderr and "alive" in p.stderr
    launch.finish()
    assert read_run(tmp_path / "run").manifest["status"] == "completed"


def test_two_launches_on_one_mesh_do_not_see_each_other(tmp_path):
    path = scenario_file(tmp_path, 5.0)
    a = Launch(path, tmp_path / "a")
    b = Launch(path, tmp_path / "b", "--connect", a.hub)  # the same Zenoh mesh
    a.finish()
    b.finish()
    ref = simulate(load_scenario(path)).logs.state
    for out in ("a", "b"):
        run = read_run(tmp_path / out)
        assert run.manifest["status"] == "completed"
        assert np.max(np.abs(run.arrays["state"] - ref)) <= 1e-9
        # Keys carry the run id: the other launch's messages never even arrive.
        assert all(d["bus"]["foreign_run"] == 0 for d in run.manifest["drones"].values())


def test_realtime_mode_paces_to_the_wall_clock_and_counts_message_ages(tmp_path):
    path = scenario_file(tmp_path, 3.0)
    t0 = time.monotonic()
    launch = Launch(path, tmp_path / "run", "--realtime")
    launch.finish()
    run = read_run(tmp_path / "run")
    starts = [e["wall"] for e in run.events if e["kind"] == "start"]
    stops = [e["wall"] for e in run.events if e["kind"] == "stop" and e.get("source")]
    assert max(stops) - min(starts) >= 3.0 * 0.95  # paced: no faster than real time
    assert time.monotonic() - t0 < 60
    assert run.manifest["outages"] == []  # (nobody flew on stale states alone, even at first)
    for i, summary in run.manifest["drones"].items():
        assert {"deadline_misses", "stale_neighbour_states"} <= set(summary)
        if int(i) == 0:  # the leader reads nobody
            assert summary["message_delay_s"]["count"] == 0
            continue
        # In wall time, from the sender's clock (one machine here): the wire's delay is
        # positive and well under a period; a state is flown on within ~2 periods of it.
        delay, stale = summary["message_delay_s"], summary["staleness_s"]
        assert delay["count"] > 100 and stale["count"] == delay["count"]
        assert 0.0 < delay["median"] <= delay["p99"] <= delay["max"] < 0.5
        assert delay["median"] < 0.02 and stale["median"] < 2.5 / 50
        assert stale["median"] >= delay["median"]
    # Zero-order hold on real messages: close to, not equal to, the lock-step result.
    ref = simulate(load_scenario(path)).logs.state
    err = np.abs(run.arrays["state"][..., 0:3] - ref[..., 0:3])
    assert np.nanmax(err) < 0.2


def test_a_real_time_drone_says_when_and_how_late_it_missed_its_deadlines(tmp_path):
    """Drone 1's process stopped for 0.4 s (SIGSTOP, SIGCONT): it wakes behind the wall
    clock and misses ticks until it has caught up; its summary keeps each miss's tick
    time and lateness, every one more than a period late, the worst about the stop."""
    from agents.drone import MISSES_KEPT

    path = scenario_file(tmp_path, 4.0)
    period = 1.0 / load_scenario(path).comm_hz
    launch = Launch(path, tmp_path / "run", "--realtime")
    pid = launch.pid(1)
    wait_until(lambda: launch.logged_rows(1) >= 100, 60, "one second of flight")
    os.kill(pid, signal.SIGSTOP)
    time.sleep(0.4)  # (the fault itself, not a wait for anything)
    os.kill(pid, signal.SIGCONT)
    launch.finish()
    d = read_run(tmp_path / "run").manifest["drones"]["1"]
    missed = d["deadline_missed"]
    assert d["deadline_misses"] >= 1 and len(missed) == min(d["deadline_misses"], MISSES_KEPT)
    assert all(0.0 <= t <= 4.0 and late > period for t, late in missed), missed
    assert max(late for _, late in missed) >= 0.4 - 2 * period, missed
    assert [t for t, _ in missed] == sorted(t for t, _ in missed)


@pytest.mark.parametrize(("sent", "started_ignoring_sigint"), [
    (signal.SIGINT, False),
    (signal.SIGINT, True),  # (a shell's background job: 'swarm launch ... &')
    (signal.SIGTERM, False)])  # ('kill PID')
def test_ctrl_c_stops_every_drone_and_still_writes_the_run(tmp_path, sent,
                                                           started_ignoring_sigint):
    launch = Launch(scenario_file(tmp_path, 60.0), tmp_path / "run", "--realtime",
                    ignore_sigint=started_ignoring_sigint)
    pids = [launch.pid(i) for i in (0, 1, 2)]
    wait_until(lambda: launch.logged_rows(0) >= 100, 60, "one second of flight")
    launch.proc.send_signal(sent)
    launch.finish(timeout=60)
    run = read_run(tmp_path / "run")
    assert run.manifest["status"] == "interrupted"
    assert any(e["kind"] == "interrupted" for e in run.events)
    assert np.isfinite(run.arrays["state"][:100]).all()
    for pid in pids:  # no drone outlives its launch
        wait_until(lambda p=pid: not Path(f"/proc/{p}").exists() or
                   "zombie" in Path(f"/proc/{p}/status").read_text().lower(), 10, f"pid {pid}")


def _agent(path: Path, launch: Launch, out: Path, *args: str) -> subprocess.Popen:
    """``swarm agent`` for drone 2, joining ``launch`` as from another machine."""
    return subprocess.Popen(
        [sys.executable, "-m", "swarm.cli", "agent", "--scenario", str(path), "--id", "2",
         "--run-id", launch.run_id, "--connect", launch.hub, "--out", str(out), *args],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def test_a_two_machine_run_is_whole_and_equals_a_local_launch(tmp_path):
    # The README's recipe on loopback: drones 0 and 1 here, drone 2 joining with
    # 'swarm agent'; its logs come back over Zenoh, checked, so the run directory has
    # every drone: the same, bit for bit, as a launch of all three here.
    path = scenario_file(tmp_path, 6.0)  # (metrics are taken after start_s, 5 s)
    local = Launch(path, tmp_path / "local")
    local.finish()
    launch = Launch(path, tmp_path / "run", "--local", "0,1")
    agent = _agent(path, launch, tmp_path / "remote")
    text = launch.finish()
    out, _ = agent.communicate(timeout=60)
    assert agent.returncode == 0, out
    run, ref = read_run(tmp_path / "run"), read_run(tmp_path / "local")
    assert run.manifest["remote_logs"] == {"2": "fetched"}, text
    for name in ("state", "reference", "rotor_speed", "wind", "saturation"):
        np.testing.assert_array_equal(run.arrays[name], ref.arrays[name], err_msg=name)
    assert run.metrics["swarm"] == ref.metrics["swarm"]
    assert run.metrics["drones"]["2"]["rms_formation_error_m"] is not None
    assert run.manifest["drones"]["2"]["exit_code"] == 0
    assert any(e.get("source") == "drone 2" for e in run.events)  # its events came too


def test_logs_that_could_not_be_fetched_are_said_and_gathered_later(tmp_path):
    path = scenario_file(tmp_path, 6.0)
    launch = Launch(path, tmp_path / "run", "--local", "0,1", "--fetch-timeout", "1")
    agent = _agent(path, launch, tmp_path / "remote", "--serve-logs", "0")
    launch.finish()
    agent.communicate(timeout=60)
    run = read_run(tmp_path / "run")
    assert run.manifest["remote_logs"]["2"].startswith("missing")
    assert run.metrics["drones"]["2"]["rms_tracking_error_m"] is None  # no data for it
    p = subprocess.run([sys.executable, "-m", "swarm.cli", "gather", str(tmp_path / "run"),
                        str(tmp_path / "remote"), "--no-plots"], cwd=ROOT, text=True,
                       capture_output=True, timeout=120)
    assert p.returncode == 0, p.stderr
    run = read_run(tmp_path / "run")
    assert run.manifest["remote_logs"]["2"] == "gathered"
    ref = simulate(load_scenario(path)).logs.state
    assert np.max(np.abs(run.arrays["state"] - ref)) <= 1e-9
    assert run.metrics["drones"]["2"]["rms_tracking_error_m"] is not None


def test_an_agent_with_a_bad_run_id_says_so(tmp_path):
    path = scenario_file(tmp_path, 1.0)
    p = subprocess.run([sys.executable, "-m", "swarm.cli", "agent", "--scenario", str(path),
                        "--id", "2", "--run-id", "", "--connect", "tcp/127.0.0.1:1"],
                       cwd=ROOT, text=True, capture_output=True, timeout=60)
    assert p.returncode == 2 and "--run-id" in p.stderr and "Traceback" not in p.stderr


def test_a_users_controller_flies_in_swarm_run_and_swarm_launch_alike(tmp_path):
    """The README's user controller (docs/user_controller.py), registered by
    --controller-module: the same trajectory from `swarm run` and a lock-step launch."""
    path = scenario_file(tmp_path, 3.0)
    module = str(ROOT / "docs" / "user_controller.py")
    flags = ["--controller-module", module, "--controller", "plain_pd"]
    ran = subprocess.run([sys.executable, "-m", "swarm.cli", "run", str(path), "--out",
                          str(tmp_path / "single"), "--no-plots", *flags], cwd=ROOT,
                         capture_output=True, text=True, timeout=300)
    assert ran.returncode == 0, ran.stdout + ran.stderr
    assert "consensus_plain_pd" in ran.stdout
    launch = Launch(path, tmp_path / "run", *flags)
    assert "completed" in launch.finish()
    run, single = read_run(tmp_path / "run"), read_run(tmp_path / "single")
    assert run.manifest["controller"] == single.manifest["controller"] == "consensus_plain_pd"
    assert np.isfinite(run.arrays["state"]).all()
    assert np.max(np.abs(run.arrays["state"][..., 0:3] - single.arrays["state"][..., 0:3])) <= 1e-9


def test_a_launch_steered_live_equals_its_replay_and_refuses_what_it_must(tmp_path):
    """A pilot steers the leader of a lock-step launch of leader_steered (no plan: the
    followers are told none, and the leader replays its recorded setpoints) through the
    Python API, among a flood of setpoints it must refuse, clamp or supersede, and
    garbage; the launch ends normally, counts them, and equals ``swarm run --steer`` of
    its log (and so does a launch replaying that log)."""
    from swarm.formation import steering
    from swarm.link.steer import Pilot

    s = load_scenario(ROOT / "scenarios" / "leader_steered.toml")
    recorded = steering.recorded(s)
    # (long enough that the run outlasts the flood: its last setpoint is applied)
    s = replace(s, duration_s=90.0, leader=replace(s.leader, steerable=(1,)))
    path = tmp_path / "scenario.toml"
    path.write_text(scenario_to_toml(s))
    launch = Launch(path, tmp_path / "run")
    with Pilot(launch.run_id, connect=launch.hub) as pilot:
        wait_until(lambda: launch.logged_rows(0) > 200, 60.0, "the leader to fly")
        pilot.velocity(0, (0.0, 1.0, 0.0))
        wait_until(lambda: launch.logged_rows(0) > 600, 60.0, "the leader to fly on")
        pilot.velocity(0, (50.0, 0.0, 0.0))  # beyond max_speed_mps: clamped
        flood = []  # 10 000 setpoints, encoded first, then sent as fast as the bus takes
        for k in range(10_000):
            to, kind = ((0, SetpointKind.POSITION), (9, SetpointKind.VELOCITY),  # no such
                        (2, SetpointKind.VELOCITY))[k % 3]  # (2: a drone nobody may steer)
            flood.append(encode_steer(SteerMessage(launch.run_id, to, kind,
                                                   (float(k % 7), 2.0, 5.0), k)))
            if k % 1000 == 0:
                flood.append(b"garbage, not a message")
        for payload in flood:
            pilot.bus.publish_raw(steer_key(launch.run_id), payload)
        pilot.position(0, (2.0, 8.0, 6.0))
        pilot.velocity(1, (0.2, 0.0, 0.0))  # the other steerable drone
    launch.finish()
    run = read_run(tmp_path / "run")
    assert run.manifest["status"] == "completed"
    leader = run.manifest["drones"]["0"]["steering"]
    assert leader["clamped"] >= 1 and leader["superseded"] > 0
    third = len(range(1, 10_000, 3))  # each refused kind: every third of the flood
    assert leader["unknown_drone"] == third and leader["not_steerable"] == third
    assert run.manifest["drones"]["0"]["bus"]["malformed"] >= 10
    log = setpoints.read(tmp_path / "run" / "steering.jsonl", s.steerable_ids)
    assert {sp.drone_id for sp in log} == {0, 1}
    # the recorded ones took effect at their ticks (or a live one of the same tick did)
    assert {sp.tick for sp in recorded} <= {sp.tick for sp in log if sp.drone_id == 0}
    # the pilot's last two were applied, so everything sent before them arrived
    assert {(0, (2.0, 8.0, 6.0)), (1, (0.2, 0.0, 0.0))} <= {(sp.drone_id, sp.value)
                                                           for sp in log}
    replay = simulate(s, steering=log)
    assert np.max(np.abs(run.arrays["state"][..., 0:3] - replay.logs.state[..., 0:3])) <= 1e-9
    last = [sp for sp in log if sp.drone_id == 0][-1]
    assert last.kind == SetpointKind.POSITION  # (the recorded home, here) and it went there
    assert np.abs(replay.logs.state[-1, 0, 0:3] - last.value).max() < 0.1
    again = Launch(path, tmp_path / "again", "--steer", str(tmp_path / "run" / "steering.jsonl"))
    again.finish()
    rerun = read_run(tmp_path / "again")
    assert np.max(np.abs(rerun.arrays["state"][..., 0:3] - replay.logs.state[..., 0:3])) <= 1e-9


@pytest.mark.skipif(shutil.which("tmux") is None, reason="needs tmux to type into a terminal")
def test_swarm_steer_flies_the_leader_from_the_keyboard(tmp_path):

    s = replace(load_scenario(ROOT / "scenarios" / "triangle_wind.toml"), duration_s=300.0)
    path = tmp_path / "scenario.toml"
    path.write_text(scenario_to_toml(s))
    launch = Launch(path, tmp_path / "run", "--realtime")  # (a pilot's pace)
    name = f"steer-{launch.run_id}"
    subprocess.run(["tmux", "new-session", "-d", "-s", name, "-x", "120", "-y", "20",
                    sys.executable, "-m", "swarm.cli", "steer", launch.run_id, "--connect",
                    launch.hub], check=True, cwd=ROOT)
    try:
        def pane() -> str:
            return subprocess.run(["tmux", "capture-pane", "-p", "-t", name],
                                  capture_output=True, text=True).stdout

        wait_until(lambda: "position [m]" in pane(), 60.0, "the leader's state on screen")
        for key in ("w", "w", "a"):
            subprocess.run(["tmux", "send-keys", "-t", name, key], check=True)
        wait_until(lambda: "+1.00   +0.50   +0.00" in pane() and "(3 sent)" in pane(), 10.0,
                   "the setpoint on screen")
        subprocess.run(["tmux", "send-keys", "-t", name, "q"], check=True)
        wait_until(lambda: (tmp_path / "run" / "drones" / "0" / "steering.jsonl").exists(),
                   10.0, "the leader to log a setpoint")
    finally:
        subprocess.run(["tmux", "kill-session", "-t", name], capture_output=True)
        launch.proc.send_signal(signal.SIGINT)  # (the rest of the run is not needed)
        launch.proc.communicate(timeout=60)
    applied = setpoints.read(tmp_path / "run" / "steering.jsonl")
    assert [sp.value for sp in applied][-1] == (1.0, 0.5, 0.0)
    assert applied[-1].drone_id == s.formation.leader  # (found by its LEADER flag)


@pytest.mark.parametrize("name", ["triangle_wind", "v5_corners"])  # (world, path frame)
def test_followers_not_told_the_plan_launch_as_they_run(tmp_path, name):

    s = load_scenario(ROOT / "scenarios" / f"{name}.toml")
    s = replace(s, duration_s=12.0, formation=replace(s.formation, plan="leader"))
    path = tmp_path / "scenario.toml"
    path.write_text(scenario_to_toml(s))
    log = tmp_path / "steer.jsonl"
    setpoints.write(log, [Setpoint(200, 0, SetpointKind.VELOCITY, (0.0, 1.5, 0.0)),
                         Setpoint(400, 0, SetpointKind.POSITION, (2.0, 4.0, 6.0))])
    Launch(path, tmp_path / "run", "--steer", str(log)).finish()
    run = read_run(tmp_path / "run")
    ref = simulate(s, steering=setpoints.read(log))
    assert np.max(np.abs(run.arrays["state"][..., 0:3] - ref.logs.state[..., 0:3])) <= 1e-9
    assert setpoints.read(tmp_path / "run" / "steering.jsonl") == setpoints.read(log)


def test_crossing_drones_keep_apart_in_a_launch(tmp_path):
    """reconfigure_swap in a launch: each drone filters against every other it hears,
    and no pair comes closer than min_separation_m less 2 cm."""
    run, ref, out = _launch_shipped("reconfigure_swap", tmp_path)
    s = load_scenario(scenario_path("reconfigure_swap"))
    p = run.arrays["state"][..., 0:3]
    d = np.linalg.norm(p[:, :, None] - p[:, None], axis=-1)
    d[:, np.arange(p.shape[1]), np.arange(p.shape[1])] = np.inf
    assert d.min() >= s.formation.min_separation_m - 0.02
    met = json.loads((out / "metrics.json").read_text())
    assert met["safety"] == ref.safety and met["safety"]["changed"] > 0
    assert met["swarm"]["min_separation_m"] >= s.formation.min_separation_m - 0.02


def test_every_drone_of_a_launch_agrees_on_the_new_slots(tmp_path):
    """replace_lost in a launch: two scripted losses, and every drone left reaches the
    same assignment (each records its own), the one the in-process run made."""
    run, ref, _ = _launch_shipped("replace_lost", tmp_path)
    s = load_scenario(scenario_path("replace_lost"))
    want = [(e["t"], e["slots"]) for e in ref.events if e["kind"] == "slots"]
    assert len(want) == len(s.losses)
    for q, (t, slots) in zip(s.losses, want, strict=True):
        assert t == pytest.approx(q.t_s) and str(q.drone) not in slots
    lost = {q.drone: q.t_s for q in s.losses}
    for i in s.drone_ids:
        mine = [(e["t"], e["slots"]) for e in run.events
                if e["kind"] == "slots" and e.get("source") == f"drone {i}"]
        expected = [w for w in want if w[0] < lost.get(i, np.inf)]
        assert mine == expected, i


@pytest.mark.parametrize("frame", [None, "path"])
def test_a_shape_change_with_new_talkers_launches_as_it_runs(tmp_path, frame):
    """A change at 2 s that mirrors the triangle and gives each follower a talker it did
    not have (and, or not, turns its offsets with the circle's heading from then on):
    every drone takes the new graph at the same tick (it waits for its new talkers'
    states), so the launch equals the run to 1e-9 m."""
    base = load_scenario(ROOT / "scenarios" / "triangle_wind.toml")
    mirrored = tuple((x, -y, z) for x, y, z in (d.offset_m for d in base.drones))
    change = ShapeChange(t_s=2.0, duration_s=2.0, offsets_m=mirrored, edges=((2, 0), (1, 2)),
                         frame=frame)
    f = replace(base.formation, edges=((1, 0), (2, 1)), changes=(change,))
    path = scenario_file(tmp_path, 5.0, formation=f)
    Launch(path, tmp_path / "run").finish()
    run, ref = read_run(tmp_path / "run"), simulate(load_scenario(path))
    assert np.max(np.abs(run.arrays["state"][..., 0:3] - ref.logs.state[..., 0:3])) <= 1e-9
    if frame is None:
        y = ref.logs.state[-1, 1:, 1] - ref.logs.state[-1, 0, 1]
        np.testing.assert_allclose(y, [-0.75, 0.75], atol=0.05)  # (mirrored: they crossed)


def test_a_session_in_a_file_launches_as_it_runs(tmp_path):
    """``swarm launch --events`` and ``swarm run --events`` fly a session's actions (a
    gust thrown at a point, a new shape, a drone lost) alike, and the launch's own
    events replay it again."""
    from swarm import actions

    path = scenario_file(tmp_path, 8.0)
    s = load_scenario(path)
    lead = np.array(s.drones[s.leader_index].initial_position_m)
    acts = [actions.gust(s, 60, lead + np.array([-2.0, 0.5, 0.0]), 10.0, 5.0),
            actions.shape(s, 90, actions.named_shape("line", 3, s.leader_index, 2.5), 2.0),
            actions.lose(250, s.drone_ids[-1])]
    session = tmp_path / "session.jsonl"
    session.write_text("".join(json.dumps(actions.as_event(s, a, "a test")) + "\n"
                               for a in acts))
    launch = Launch(path, tmp_path / "run", "--events", str(session))
    assert "completed" in launch.finish()
    run = read_run(tmp_path / "run")
    ref = simulate(actions.amend(s, acts))
    assert np.nanmax(np.abs(run.arrays["state"][..., 0:3] - ref.logs.state[..., 0:3])) <= 1e-9
    assert np.array_equal(np.isnan(run.arrays["state"]), np.isnan(ref.logs.state))
    assert actions.read(tmp_path / "run" / "events.jsonl", s) == acts
    out = subprocess.run([sys.executable, "-m", "swarm.cli", "run", str(path), "--events",
                          str(tmp_path / "run"), "--out", str(tmp_path / "again"),
                          "--no-plots"], cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    again = read_run(tmp_path / "again").arrays["state"]
    assert np.nanmax(np.abs(again - ref.logs.state)) == 0.0


def _or_end(drive, control, seen):
    """Run ``drive(control)``; if it fails, keep why in ``seen`` and let the run go on to
    its end (a run left paused would wait for ever)."""
    try:
        drive(control)
    except BaseException as exc:
        seen["error"] = repr(exc)
        control.set_speed(1.0)
        control.resume()


@pytest.mark.parametrize("topology", ["mesh", "star", "shards"])
def test_the_cockpit_pauses_steps_and_acts_and_the_session_replays(tmp_path, topology):
    """A lock-step launch under the gate, driven through RunControl: paused, every
    drone stops at the same tick and stays; a step moves them one exchange; actions
    taken live (a gust, a shape, a loss) land at the ticks logged; and the run equals
    the in-process engine flying those actions, to 1e-9 m."""
    import threading

    from swarm import actions
    from swarm.link.launch import LaunchOptions, launch

    path = scenario_file(tmp_path, 8.0)
    s = load_scenario(path)
    seen: dict = {}

    def drive(control):
        def flying():
            return control.ticks()

        wait_until(lambda: control.status()["t"] > 1.0, 60.0, "the drones to fly 1 s")
        control.pause()
        held = control.gate
        wait_until(lambda: set(flying().values()) == {held}, 10.0, "every drone at the gate")
        t_end = time.monotonic() + 0.4  # paused, it stays: nobody moves for a while
        while time.monotonic() < t_end:
            assert set(flying().values()) == {held}
        seen["held"] = held
        seen["paused"] = control.status()["state"]
        control.step()
        wait_until(lambda: set(flying().values()) == {held + 1}, 10.0, "one step")
        seen["gust"] = control.act(lambda sc, k: actions.gust(sc, k, (0.0, 0.0, 1.0), 0.0, 5.0))
        seen["shape"] = control.act(lambda sc, k: actions.shape(
            sc, k, actions.named_shape("column", 3, sc.leader_index, 2.0), 1.0))
        try:
            control.act(lambda sc, k: actions.lose(k, 7))
        except ValueError as exc:
            seen["refused"] = str(exc)
        control.set_speed(None)
        control.resume()
        wait_until(lambda: control.status()["t"] > 4.0, 60.0, "the drones to fly 4 s")
        seen["lose"] = control.act(lambda sc, k: actions.lose(k, sc.drone_ids[-1]))

    def on_bus(bus, scenario, run_id, control, monitor):
        seen["control"] = control
        threading.Thread(target=_or_end, args=(drive, control, seen), daemon=True).start()

    shards = topology == "shards"  # (drones 0 and 1 in one process, 2 in another)
    out = launch(LaunchOptions(scenario=path, out=tmp_path / "run", cockpit=True, speed=2.0,
                               topology="auto" if shards else topology, on_bus=on_bus,
                               plots=False, processes=2 if shards else None))
    assert "error" not in seen, seen["error"]
    control = seen["control"]
    assert seen["paused"] == "paused" and "7 is not a drone id" in seen["refused"]
    assert seen["gust"].tick == seen["shape"].tick == seen["held"] + 2
    assert control.refused == 1 and len(control.actions) == 3
    run = read_run(out)
    assert run.manifest["status"] == "completed"
    taken = actions.read(out / "events.jsonl", s)
    assert taken == control.actions
    ref = simulate(actions.amend(s, taken))
    assert np.nanmax(np.abs(run.arrays["state"][..., 0:3] - ref.logs.state[..., 0:3])) <= 1e-9
    assert np.array_equal(np.isnan(run.arrays["state"]), np.isnan(ref.logs.state))
    lost = seen["lose"]
    row = lost.tick * s.comm_every // s.log_every
    alive = np.isfinite(run.arrays["state"][:, -1, 0])
    assert alive[:row].all() and not alive[row + 1:].any()
    assert [(f["drone_id"], f["t"]) for f in run.manifest["faults"]] == [
        (s.drone_ids[-1], lost.tick * s.comm_every * s.dt_s)]  # (logged as a fault)


def test_a_remote_agent_joins_a_cockpit_launch_with_no_flag_and_waits_at_its_gate(tmp_path):
    """The launch's start says it is gated (Command.START_GATED): a drone that joins
    with a plain 'swarm agent' is held at the gate with the launcher's own, where
    without the gate it would wait on its held neighbours until it stalled."""
    import threading

    from swarm.link.launch import LaunchOptions, launch
    from swarm.link.transport import free_tcp_endpoint

    path = scenario_file(tmp_path, 5.0)
    s = load_scenario(path)
    hub, seen = free_tcp_endpoint(), {}
    pause_s = 7.0  # longer than the agent's stall timeout

    def drive(control):
        wait_until(lambda: control.status()["t"] > 1.0, 60.0, "the drones to fly 1 s")
        control.pause()
        held = control.gate
        wait_until(lambda: control.ticks() == {i: held for i in s.drone_ids}, 10.0,
                   "every drone, the remote one too, at the gate")
        end = time.monotonic() + pause_s
        while time.monotonic() < end:
            assert control.ticks() == {i: held for i in s.drone_ids}
            time.sleep(0.1)
        control.resume()

    def on_bus(bus, scenario, run_id, control, monitor):
        seen["agent"] = subprocess.Popen(
            [sys.executable, "-m", "swarm.cli", "agent", "--scenario", str(path), "--id", "2",
             "--run-id", run_id, "--connect", hub, "--out", str(tmp_path / "remote"),
             "--stall-timeout", "5"],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        threading.Thread(target=_or_end, args=(drive, control, seen), daemon=True).start()

    # (paced: as fast as it goes, a loaded machine's drones could end before the pause)
    out = launch(LaunchOptions(scenario=path, out=tmp_path / "run", cockpit=True, speed=1.0,
                               local_ids=(0, 1), endpoints=Endpoints(listen=(hub,)),
                               on_bus=on_bus, plots=False))
    agent_out, _ = seen["agent"].communicate(timeout=60)
    assert "error" not in seen, seen["error"]
    assert seen["agent"].returncode == 0, agent_out
    run = read_run(out)
    assert run.manifest["status"] == "completed"
    assert run.manifest["remote_logs"] == {"2": "fetched"}
    starts = [e for e in run.events if e["kind"] == "start" and e.get("drone_id") == 2]
    assert starts and starts[0]["detail"] == "lock-step, gated"
    ref = simulate(s).logs.state
    assert np.nanmax(np.abs(run.arrays["state"] - ref)) <= 1e-9


def test_the_cockpit_pauses_a_real_time_launch_without_a_catch_up(tmp_path):
    """Real time under the gate: a pause holds every drone at one tick, and the time it
    lasted does not count against their deadlines (no sprint to catch up: the flight
    after it runs at about 1x, and the run is longer by the pause); a loss taken live
    stops the drone at its tick."""
    import threading

    from swarm import actions
    from swarm.link.launch import LaunchOptions, launch

    path = scenario_file(tmp_path, 6.0)
    s = load_scenario(path)
    seen: dict = {}
    pause_s = 1.5

    def drive(control):
        wait_until(lambda: control.status()["t"] > 1.0, 60.0, "the drones to fly 1 s")
        control.pause()
        wait_until(lambda: set(control.ticks().values()) == {control.gate}
                   and control.status()["state"] == "paused", 10.0, "every drone held")
        held = control.ticks()
        end = time.monotonic() + pause_s
        while time.monotonic() < end:  # (held all along)
            assert control.ticks() == held
        seen["lose"] = control.act(lambda sc, k: actions.lose(k, sc.drone_ids[-1]))
        control.resume()
        t0, w0 = control.status()["t"], time.monotonic()
        wait_until(lambda: control.status()["t"] > t0 + 2.0, 30.0, "2 s more of flight")
        seen["rate"] = (control.status()["t"] - t0) / (time.monotonic() - w0)

    def on_bus(bus, scenario, run_id, control, monitor):
        threading.Thread(target=_or_end, args=(drive, control, seen), daemon=True).start()

    out = launch(LaunchOptions(scenario=path, out=tmp_path / "run", realtime=True,
                               cockpit=True, on_bus=on_bus, plots=False))
    assert "error" not in seen, seen["error"]
    run = read_run(out)
    assert run.manifest["status"] == "completed"
    assert 0.8 < seen["rate"] < 1.25  # (a catch-up would run far faster than 1x)
    starts = [e["wall"] for e in run.events if e["kind"] == "start" and e.get("source")]
    stops = [e["wall"] for e in run.events if e["kind"] == "stop" and e.get("source")
             and e["drone_id"] != s.drone_ids[-1]]
    assert max(stops) - min(starts) >= 6.0 + pause_s * 0.95
    row = seen["lose"].tick * s.comm_every // s.log_every
    alive = np.isfinite(run.arrays["state"][:, -1, 0])
    assert alive[:row].all() and not alive[row + 1:].any()


def test_a_rogue_publisher_s_states_are_refused_counted_and_reported(tmp_path):
    """Without --tls anyone who reaches the hub can publish in a drone's name. Valid
    states in the leader's name, 3 m off, for ticks ahead of the real ones, sent in
    bursts while a lock-step launch flies: each follower refuses the second state of a
    tick that says something else and any past the ahead limit, counts them, and the
    launcher's summary and manifest report them."""
    s = load_scenario(scenario_file(tmp_path, 6.0))
    path = tmp_path / "scenario.toml"
    launch = Launch(path, tmp_path / "run")
    lead = s.formation.leader
    followers = tuple(d for d in s.drone_ids if d != lead)
    with ZenohBus(launch.run_id, Endpoints(connect=(launch.hub,))) as rogue:
        wait_until(lambda: rogue.alive_ids() >= set(s.drone_ids), 120.0, "the drones")
        x = np.zeros(12)
        x[0:3] = np.add(s.drones[s.leader_index].initial_position_m, [0.0, 3.0, 0.0])
        bursts = 0
        while launch.proc.poll() is None and bursts < 400:
            for tick in range(0, s.steps // s.comm_every, 2):
                rogue.publish_state(StateMessage(launch.run_id, lead, tick, tick / s.comm_hz,
                                                 x, np.zeros(4), x[0:3], np.full(4, 400.0),
                                                 flags=1), to=followers)
            bursts += 1
    out = launch.finish()
    refused = read_run(tmp_path / "run").manifest["refused_states"]
    assert refused["conflicting"] + refused["too_far_ahead"] > 0, refused
    assert set(refused["by_drone"]) <= {str(d) for d in followers}
    assert f"refused states: {refused['conflicting']} conflicting" in out
    assert "a rogue publisher?" in out
