"""Network faults on real links: every drone in a network namespace of its own, the
launcher in another, each drone's traffic through the fault relay (tests/net/).

The layout and why it is a router with clients: ``tests/net/flight.py``. The faults:
20 ms +- 5 ms on each drone's way up (so every state crosses one faulty hop), 2 %
of chunks lost (over TCP, which is all Zenoh uses here, a loss is one RTO late, 200 ms,
with what is behind it), and a 3 s partition of one follower: its veth set down, then
up. Zenoh's lease (10 s by default) is well above the partition, so nobody is declared
lost.

Skipped, with the reason, where namespaces cannot be made (not root, no iproute2, a
container that forbids ``ip netns add``).
"""

from __future__ import annotations

import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from docs_scripts import readme_blocks
from net import netns
from net.flight import fly, sim_time
from net.relay import Faults

from swarm.analysis.outage import formation_error_between, outage_summary
from swarm.analysis.rundir import read_run
from swarm.engine.sim import simulate
from swarm.link.lockstep import SLACK_TICKS
from swarm.scenario import load_scenario, scenario_to_toml

ROOT = Path(__file__).resolve().parent.parent
WHY_NOT = netns.unavailable()


def on_real_links(test):
    """A test that flies through namespaces: slow, a network test, and skipped with
    the reason where namespaces cannot be made."""
    for mark in (pytest.mark.slow, pytest.mark.network,
                 pytest.mark.skipif(WHY_NOT is not None,
                                    reason=f"no network namespaces: {WHY_NOT}")):
        test = mark(test)
    return test


LINK = Faults(delay_s=0.020, jitter_s=0.005, loss=0.02, rto_s=0.2)
PARTITION_S = 3.0
FOLLOWER = 2  # the drone partitioned (a follower of triangle_wind: 0 leads)
ROW_DELAY_MS = 50  # the row of the delay table that CI flies again


def _scenario(tmp: Path, seconds: float) -> Path:
    s = replace(load_scenario(ROOT / "scenarios" / "triangle_wind.toml"), duration_s=seconds)
    path = tmp / "scenario.toml"
    path.write_text(scenario_to_toml(s))
    return path


def _link(_: int) -> Faults:
    return replace(LINK)  # (a Faults of its own a relay: one drone's may change alone)


@on_real_links
def test_lock_step_through_delay_loss_and_a_partition_equals_swarm_run(tmp_path):
    path = _scenario(tmp_path, 6.0)
    s = load_scenario(path)
    rows_a_tick = s.comm_every // s.log_every

    def during(f):
        f.wait_rows(FOLLOWER, 150)  # (1.5 s flown)
        before = {i: f.rows(i) for i in s.drone_ids}
        down, up = f.partition(FOLLOWER, PARTITION_S)
        after = {i: f.rows(i) for i in s.drone_ids}
        rows0 = f.rows(FOLLOWER)
        while f.rows(FOLLOWER) == rows0 and time.time() - up < 30:
            time.sleep(0.01)  # (polling the log: when the partitioned drone flies again)
        return before, after, time.time() - down

    flown = fly(path, tmp_path, faults=_link, during=during)
    assert flown.launcher_code == 0, flown.launcher
    before, after, stalled_s = flown.during
    # The run waits out the partition: the follower logs nothing while cut off, and
    # nobody gets more than the lock-step slack ahead of it.
    assert after[FOLLOWER] - before[FOLLOWER] <= 2 * rows_a_tick
    assert all(after[i] - before[i] <= (SLACK_TICKS + 2) * rows_a_tick for i in s.drone_ids)
    # It moves again within a few seconds of the heal (TCP's retransmission backoff),
    # before the launcher's stall timeout (5 s) would have ended the run.
    assert PARTITION_S <= stalled_s < 5.0 + PARTITION_S
    run = read_run(flown.out)
    assert run.manifest["status"] == "completed", flown.launcher
    assert run.manifest["remote_logs"] == {str(i): "fetched" for i in s.drone_ids}
    assert not [e for e in run.events if e["kind"] in ("drone_lost", "stall", "killed")]
    # Nothing lost, whatever the delay and the partition: swarm run's result exactly.
    ref = simulate(s)
    a, b = run.arrays["state"], ref.logs.state
    assert a.shape == b.shape and np.isfinite(a).all()
    assert np.max(np.abs(a[..., 0:3] - b[..., 0:3])) <= 1e-9
    # The stall is in the drones' summaries: the cut-off follower and its mutual
    # neighbour waited it out, re-sending every 50 ms.
    for i in (1, FOLLOWER):
        d = run.manifest["drones"][str(i)]
        assert d["wait_s"] >= PARTITION_S * 0.9 and d["resends"] >= 20, (i, d)
    stats = flown.relays
    assert all(st.lost > 0 for st in stats.values()), stats  # (the losses happened)
    (flown.out / "partition.json").write_text(json.dumps({  # (for whoever reads the run)
        "partitioned": FOLLOWER, "partition_s": PARTITION_S, "stalled_s": stalled_s,
        "wait_s": {i: d["wait_s"] for i, d in run.manifest["drones"].items()},
        "resends": {i: d["resends"] for i, d in run.manifest["drones"].items()},
        "relay_lost_chunks": {i: st.lost for i, st in stats.items()}}, indent=2))


@on_real_links
def test_real_time_flies_on_through_a_partition_and_rejoins(tmp_path):
    path = _scenario(tmp_path, 13.0)
    s = load_scenario(path)

    def during(f):
        f.wait_rows(FOLLOWER, 700, deadline_s=120)  # (t = 7 s: formed up, on the circle)
        return f.partition(FOLLOWER, PARTITION_S)

    flown = fly(path, tmp_path, faults=_link, launch_args=("--realtime",),
                agent_args=("--realtime",), during=during)
    assert flown.launcher_code == 0, flown.launcher
    run = read_run(flown.out)
    assert run.manifest["status"] == "completed", flown.launcher
    assert set(flown.agent_codes.values()) == {0}, flown.agents
    # Under the lease: nobody was declared lost, and every log is whole.
    assert not [e for e in run.events if e["kind"] in ("drone_lost", "stall", "killed")]
    assert run.manifest["remote_logs"] == {str(i): "fetched" for i in s.drone_ids}
    assert np.isfinite(run.arrays["state"]).all()
    t0, t1 = (sim_time(run.events, w) for w in flown.during)
    assert abs((t1 - t0) - PARTITION_S) < 0.1
    drones = run.manifest["drones"]
    # The link's delay, as the other follower measured it, sender to inbox (one
    # machine: one clock): 20 ms +- 5 plus a few of loopback. The spread is the
    # jitter and the losses: a state held behind a lost chunk comes with the ones
    # after it, and only the newest is flown on (and counted), so the 200 ms RTOs
    # show little in the p99; the relays counted them.
    d1 = drones["1"]["message_delay_s"]
    assert 0.018 <= d1["median"] <= 0.030, d1
    assert d1["p99"] >= d1["median"] + 0.004, d1
    assert all(st.lost > 0 for st in flown.relays.values()), flown.relays
    # It heard the cut-off drone's states again after the heal: first those held during
    # the partition, older than the staleness bound. How old the oldest it counted was
    # depends on how the backlog came (only the newest at each tick is counted): 2.7-3.1 s
    # on a quiet machine, 1.9 s seen on a loaded one.
    assert drones["1"]["staleness_s"]["max"] > s.formation.staleness_s
    # The cut-off follower heard nobody for 3 s: its neighbours' states went stale
    # (older than formation.staleness_s, 0.5 s) and it flew on the deviation it last
    # heard, as references.py says (the scenario's law is pva), in formation within
    # a few tens of centimetres; then it rejoined.
    assert drones[str(FOLLOWER)]["stale_neighbour_states"] >= 50
    # Its reference less its slot on the plan (the leader's reference, which is the
    # plan, plus the offsets) is the deviation it last heard: constant from when the
    # states went stale until the partition healed, and moving again once it rejoined.
    # (Its loop blocks in its publisher for part of the partition, once the socket's
    # buffer is full, and then catches up: its simulated time trails the wall by up to
    # some 0.6 s then, so the window stops short of the heal by that.)
    t, ref = run.arrays["t"], run.arrays["reference"][..., 0:3]
    off = np.array([d.offset_m for d in s.drones])
    lead, me = s.drone_ids.index(s.formation.leader), s.drone_ids.index(FOLLOWER)
    held = ref[:, me] - (ref[:, lead] + off[me] - off[lead])
    cut = (t >= t0 + s.formation.staleness_s + 0.2) & (t < t1 - 0.7)
    assert cut.sum() >= 100
    assert np.ptp(held[cut], axis=0).max() < 1e-9
    assert np.ptp(held[t >= t1 + 1.5], axis=0).max() > 1e-3
    during = formation_error_between(run, t0, t1)[FOLLOWER]
    assert during.samples >= 250 and during.max_m < 0.5, during
    rejoined = formation_error_between(run, t1 + 1.0, s.duration_s)[FOLLOWER]
    assert rejoined.max_m < 0.35, rejoined
    # The drone logged the spell it flew on nothing fresh, and the manifest has it: from
    # the staleness bound after the cut to about the heal (its loop trails the wall by up
    # to some 0.6 s then; the states flow again a moment after the link: 1 s was seen on
    # a loaded machine), the newest state about the partition's age, and the errors.
    spells = [o for o in run.manifest["outages"] if o["drone_id"] == FOLLOWER]
    assert len(spells) == 1, run.manifest["outages"]
    (spell,) = spells
    bound = t0 + s.formation.staleness_s
    assert bound - 0.1 <= spell["t0_s"] <= bound + 0.3
    assert t1 - 0.8 <= spell["t1_s"] <= t1 + 2.0
    assert PARTITION_S * 0.7 <= spell["newest_state_age_max_s"] <= PARTITION_S + 2.0
    mine = spell["formation_error_m"][str(FOLLOWER)]
    inside = formation_error_between(run, spell["t0_s"], spell["t1_s"])[FOLLOWER]
    assert (mine["rms"], mine["max"]) == (inside.rms_m, inside.max_m)
    # What the manifest and the run give for the window, in one record (kept beside
    # the run for whoever reads it).
    summary = outage_summary(run, t0, t1)
    (flown.out / "partition.json").write_text(json.dumps(summary, indent=2))
    got = summary["drones"][str(FOLLOWER)]
    assert got["formation_error_max_m"] == during.max_m
    assert got["staleness_s"]["count"] > 0 and got["message_delay_s"]["median"] > 0.015


# ---------------------------------------------------------------------------------------
# the README's table of formation error against link delay (docs/net_delay_table.py)


def test_the_readme_delay_table_is_the_measured_one():
    gen = readme_blocks.load("net_delay_table")
    measured = readme_blocks.measured(gen.MEASURED)  # strict JSON: no NaN or Infinity
    assert readme_blocks.shown(gen.BLOCK) == gen.table(measured)
    rows = measured["rows"]
    assert {(r["controller"], r["delay_ms"]) for r in rows} == {
        (label, d) for label, _, _ in gen.CASES for d in gen.DELAYS_MS}
    assert all(r["status"] == "completed" for r in rows)
    # What the README says of it: consensus-LADRC's error grows with the delay, and
    # decentralised PD, which reads no neighbour, flies the same at every delay.
    by = {label: {r["delay_ms"]: r["rms_formation_error_m"] for r in rows
                  if r["controller"] == label} for label, _, _ in gen.CASES}
    consensus, decentralised = (by[label] for label, _, _ in gen.CASES)
    assert consensus[100] > consensus[50] > consensus[20] > max(consensus[0], consensus[10])
    assert max(decentralised.values()) - min(decentralised.values()) < 1e-9
    # The links delayed what they were set to: the followers measured it, to a few ms.
    for r in rows:
        assert r["delay_ms"] / 1e3 <= r["message_delay_median_s"] < r["delay_ms"] / 1e3 + 0.01


@on_real_links
def test_a_row_of_the_delay_table_flies_again_to_within_its_tolerance(tmp_path):
    gen = readme_blocks.load("net_delay_table")
    published = next(r for r in readme_blocks.measured(gen.MEASURED)["rows"]
                     if r["coupling"] == "consensus" and r["delay_ms"] == ROW_DELAY_MS)
    label, coupling, kind = gen.CASES[0]
    again = gen.fly_row(label, coupling, kind, ROW_DELAY_MS, tmp_path)
    assert again["status"] == "completed"
    assert abs(again["message_delay_median_s"] - published["message_delay_median_s"]) < 0.005
    # Real time on a shared 2-core machine: the scheduler's delays add to the link's.
    # Within half the published RMS error, or 1 cm.
    err, pub = again["rms_formation_error_m"], published["rms_formation_error_m"]
    assert abs(err - pub) <= max(0.5 * pub, 0.01), (err, pub)
