"""Shards: several drones in one process (``agents.shard``), any split of a scenario's
drones equal to the in-process engine to 1e-9 m, losses, handovers, shape changes and
steering included.

The fast tests fly the shards on threads of this process, each on its own bus of one
``InProcessHub`` (no socket, as ``tests/test_lockstep_memory.py`` flies drones); the slow
ones run ``swarm launch --processes`` and a remote ``swarm agent --ids`` over Zenoh.
"""

from __future__ import annotations

import json
import random
import subprocess
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from agents.drone import EXIT_CRASHED, EXIT_OK, DroneOptions, main
from swarm.analysis.rundir import read_run
from swarm.engine.logs import Logs
from swarm.engine.sim import simulate
from swarm.formation.shapes import scheduled_losses
from swarm.link.launch import LaunchError, LaunchOptions, launch, split_shards
from swarm.link.messages import Command, ControlMessage
from swarm.link.transport import InProcessHub
from swarm.model.envelope import Envelope
from swarm.scenario import Loss, Scenario, load_scenario, scenario_path, scenario_to_toml

ROOT = Path(__file__).resolve().parents[1]
RUN = "shards"
DEADLINE_S = 180.0  # a whole run on a shared 2-core machine [s]
# replace_lost's losses brought into a short run, the leader's (drone 0) second
LOSSES = {"replace_lost": {"losses": (Loss(t_s=2.0, drone=1), Loss(t_s=4.0, drone=0))}}


def shortened(tmp: Path, name: str, seconds: float, **changes: object) -> tuple[Path, Scenario]:
    s = replace(load_scenario(scenario_path(name)), duration_s=seconds, **changes)
    path = tmp / f"{name}.toml"
    path.write_text(scenario_to_toml(s))
    return path, load_scenario(path)


def fly_shards(path: Path, s: Scenario, out: Path,
               split: list[tuple[int, ...]]) -> dict[tuple[int, ...], int]:
    """Each shard of ``split`` on a thread and a bus of its own; a test bus says start
    once every drone is alive. The exit code of each."""
    hub = InProcessHub()
    launcher = hub.bus(RUN)
    codes: dict[tuple[int, ...], int] = {}

    def fly(ids: tuple[int, ...]) -> None:
        bus = hub.bus(RUN)
        opts = DroneOptions(scenario=path, drone_id=ids[0], shard_ids=ids, run_id=RUN,
                            out=out, probe_s=0.0, stall_timeout_s=60.0)
        try:
            codes[ids] = main(opts, bus)
        finally:
            bus.close()

    threads = [threading.Thread(target=fly, args=(g,), daemon=True) for g in split]
    for t in threads:
        t.start()
    assert launcher.wait_alive(s.drone_ids, DEADLINE_S) == set()
    launcher.publish_control(ControlMessage(RUN, Command.START, -1, 0.0, time.time()))
    end = time.monotonic() + DEADLINE_S
    for t in threads:
        t.join(max(end - time.monotonic(), 0.0))
    assert not any(t.is_alive() for t in threads), "a shard never finished"
    launcher.close()
    return codes


def logged(s: Scenario, out: Path) -> np.ndarray:
    dt_log = s.log_every * s.dt_s
    return np.concatenate([Logs.load(out / "drones" / str(i), dt_log).state
                           for i in s.drone_ids], axis=1)


def assert_as_run(s: Scenario, out: Path) -> None:
    got, ref = logged(s, out), simulate(s).logs.state
    np.testing.assert_array_equal(np.isnan(got), np.isnan(ref))  # (the lost drones' ends)
    assert np.nanmax(np.abs(got[..., 0:3] - ref[..., 0:3])) <= 1e-9


def random_split(ids: tuple[int, ...], parts: int, seed: int) -> list[tuple[int, ...]]:
    """``ids`` dealt at random into ``parts`` non-empty shards (not consecutive)."""
    rng = random.Random(seed)
    shuffled = list(ids)
    rng.shuffle(shuffled)
    return [tuple(sorted(shuffled[k::parts])) for k in range(parts)]


# ---------------------------------------------------------------------- the split


@pytest.mark.parametrize("n,p", [(1, 1), (3, 2), (7, 3), (12, 5), (25, 4), (4, 9)])
def test_split_shards_deals_consecutive_ids_evenly(n, p):
    ids = tuple(range(10, 10 + n))
    split = split_shards(ids, p)
    assert len(split) == min(n, p) and all(split)
    assert tuple(i for g in split for i in g) == ids  # each once, in order
    sizes = [len(g) for g in split]
    assert max(sizes) - min(sizes) <= 1


def test_split_shards_refuses_no_process():
    with pytest.raises(ValueError, match="at least 1"):
        split_shards((0, 1), 0)


@pytest.mark.parametrize("changes,refusal", [
    ({"processes": 0}, "at least 1"),
    ({"processes": 2, "topology": "star"}, "neither mesh nor star"),
])
def test_a_launch_in_shards_refuses_what_it_cannot_fly(tmp_path, changes, refusal):
    path, _ = shortened(tmp_path, "triangle_wind", 1.0)
    with pytest.raises(LaunchError, match=refusal):  # (before any process starts)
        launch(LaunchOptions(scenario=path, out=tmp_path / "run", **changes))
    assert not (tmp_path / "run").exists()


# ---------------------------------------------------------------------- in one process


@pytest.mark.slow  # (five flights of seconds each: the fast loop keeps under 3 minutes)
@pytest.mark.parametrize("name,seconds,parts,seed", [
    ("triangle_wind", 4.0, 2, 1),
    ("v7_lemniscate", 4.0, 3, 2),  # (a path-frame V: headings on the wire)
    ("reconfigure_swap", 8.0, 2, 3),  # (a shape change with new talkers)
    ("leader_steered", 8.0, 2, 4),  # (the leader replays its setpoints)
    ("replace_lost", 7.0, 3, 5),  # (a follower, then the leader lost: a handover)
])
def test_any_split_over_shards_flies_as_swarm_run(tmp_path, name, seconds, parts, seed):
    path, s = shortened(tmp_path, name, seconds, **LOSSES.get(name, {}))
    split = random_split(s.drone_ids, parts, seed)
    codes = fly_shards(path, s, tmp_path / "run", split)
    assert set(codes.values()) == {EXIT_OK}, codes
    assert_as_run(s, tmp_path / "run")
    for i in s.drone_ids:  # every drone's own summary and events, as a process writes
        done = json.loads((tmp_path / "run" / "drones" / str(i) / "done.json").read_text())
        assert done["exit_code"] == EXIT_OK and done["conflicting_states"] == 0


def test_one_shard_of_every_drone_flies_as_swarm_run(tmp_path):
    path, s = shortened(tmp_path, "v5_corners", 3.0)
    fly_shards(path, s, tmp_path / "run", [s.drone_ids])
    assert_as_run(s, tmp_path / "run")


def test_a_crashed_drone_leaves_its_shard_which_flies_on(tmp_path):
    # Drone 2 starts below the ground: it leaves its flight envelope on its first step.
    s0 = load_scenario(scenario_path("triangle_wind"))
    drones = (*s0.drones[:2], replace(s0.drones[2], initial_position_m=(4.7, -0.75, -1.0)))
    path, s = shortened(tmp_path, "triangle_wind", 4.0, drones=drones,
                        envelope=Envelope(ground_z_m=-0.5))
    codes = fly_shards(path, s, tmp_path / "run", [(0,), (1, 2)])
    assert codes == {(0,): EXIT_OK, (1, 2): EXIT_CRASHED}
    x = logged(s, tmp_path / "run")
    assert np.isfinite(x[-1, :2]).all() and not np.isfinite(x[-1, 2]).any()
    ev = [json.loads(line) for line in
          (tmp_path / "run" / "drones" / "1" / "events.jsonl").read_text().splitlines()]
    assert any(e["kind"] == "drone_lost" and e["drone_id"] == 2 for e in ev), ev
    done = json.loads((tmp_path / "run" / "drones" / "2" / "done.json").read_text())
    assert done["exit_code"] == EXIT_CRASHED and done["crashes"]


# ---------------------------------------------------------------------- processes


def _launch(path: Path, out: Path, *args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "swarm.cli", "launch", str(path), "--out", str(out),
         "--no-plots", *args], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        text=True)


@pytest.mark.slow
@pytest.mark.network
def test_a_launch_in_shards_equals_swarm_run_losses_and_handover_included(tmp_path):
    path, s = shortened(tmp_path, "replace_lost", 7.0, **LOSSES["replace_lost"])
    proc = _launch(path, tmp_path / "run", "--processes", "3")
    text, _ = proc.communicate(timeout=600)
    assert proc.returncode == 0, text
    assert f"{len(s.drones)} drones in 3 local processes" in text
    run = read_run(tmp_path / "run")
    assert run.manifest["status"] == "completed"
    assert run.manifest["shards"] == [list(g) for g in split_shards(s.drone_ids, 3)]
    a, b = run.arrays["state"][..., 0:3], simulate(s).logs.state[..., 0:3]
    np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
    assert np.nanmax(np.abs(a - b)) <= 1e-9
    took = [e for e in run.events if e["kind"] == "leader_change"]
    assert took and all(e["replaces"] == 0 for e in took)  # (every drone saw the handover)
    assert len(scheduled_losses(s)) == 2


@pytest.mark.slow
@pytest.mark.network
def test_local_and_remote_shards_mix_and_equal_swarm_run(tmp_path):
    path, s = shortened(tmp_path, "v7_lemniscate", 4.0)
    ids = s.drone_ids
    here, there = ids[:4], ids[4:]
    proc = _launch(path, tmp_path / "run", "--local", ",".join(map(str, here)),
                   "--processes", "2")
    seen = []
    while "run " not in (line := proc.stdout.readline()) and line:
        seen.append(line)
    assert line, seen
    run_id = line.split()[1].rstrip(":")
    hub = line.split("hub ")[1].split(",")[0]
    agent = subprocess.run(
        [sys.executable, "-m", "swarm.cli", "agent", "--scenario", str(path),
         "--ids", ",".join(map(str, there)), "--run-id", run_id, "--connect", hub,
         "--out", str(tmp_path / "remote")], cwd=ROOT, capture_output=True, text=True,
        timeout=600)
    text, _ = proc.communicate(timeout=600)
    assert agent.returncode == 0, agent.stdout + agent.stderr
    assert proc.returncode == 0, text
    run = read_run(tmp_path / "run")
    assert run.manifest["remote_logs"] == {str(i): "fetched" for i in there}
    a, b = run.arrays["state"][..., 0:3], simulate(s).logs.state[..., 0:3]
    assert np.nanmax(np.abs(a - b)) <= 1e-9
