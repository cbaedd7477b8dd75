"""Formation shape changes, slot assignment and scripted losses (issue 26), in-process.

Closed forms and properties: the blended slots against central differences (C2), the
assignment against a brute-force search, the engine's references against the analysis'
planned offsets, and the loader's errors. The launches (every drone agreeing, launch ==
run) are in tests/test_distributed.py.
"""

from __future__ import annotations

import itertools
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarm.analysis.report import formation_errors
from swarm.engine.sim import simulate
from swarm.formation import shapes
from swarm.formation.references import References
from swarm.formation.slots import world_offsets
from swarm.formation.trajectory import T_HEADING, evaluate
from swarm.scenario import (
    Loss,
    ScenarioError,
    ShapeChange,
    load_scenario,
    parse_scenario,
    scenario_to_toml,
)

ROOT = Path(__file__).resolve().parent.parent
SWAP = ROOT / "scenarios" / "reconfigure_swap.toml"
LOST = ROOT / "scenarios" / "replace_lost.toml"


# ------------------------------------------------------------------------ assignment


def brute_force(current: np.ndarray, slots: np.ndarray) -> float:
    """The least total distance over every injective choice of slots."""
    return min(sum(np.linalg.norm(slots[k] - current[f]) for f, k in enumerate(pick))
               for pick in itertools.permutations(range(len(slots)), len(current)))


points = st.lists(st.tuples(*[st.floats(-10, 10, allow_nan=False)] * 3), min_size=1,
                  max_size=6)


@settings(max_examples=60, deadline=None)
@given(points, points)
def test_nearest_slots_are_the_least_total_distance(a, b):
    current, slots = (np.array(a), np.array(b)) if len(a) <= len(b) else (np.array(b),
                                                                          np.array(a))
    took = shapes.nearest(current, slots)
    assert len(set(took.tolist())) == len(current)  # one drone a slot
    cost = sum(np.linalg.norm(slots[k] - current[f]) for f, k in enumerate(took))
    assert cost <= brute_force(current, slots) + 1e-9


def test_after_a_loss_the_leader_keeps_the_lead_and_the_rest_close_ranks():
    s = load_scenario(LOST)
    refs = References(s)
    lost = s.drone_ids.index(s.losses[0].drone)
    refs.lose(lost, 600)
    slot_of = refs.shapes.slot_of
    alive = [i for i in range(len(s.drones)) if i != lost]
    assert slot_of[s.leader_index] == s.leader_index
    # the first len(alive) slots, one drone each, with the least distance flown
    assert sorted(slot_of[alive].tolist()) == list(range(len(alive)))
    offsets = np.array([d.offset_m for d in s.drones])
    followers = [i for i in alive if i != s.leader_index]
    flown = sum(np.linalg.norm(offsets[slot_of[i]] - offsets[i]) for i in followers)
    free = [k for k in range(len(alive)) if k != s.leader_index]
    assert flown <= brute_force(offsets[followers], offsets[free]) + 1e-9
    # a drone that moved up listens to whom its new slot listens
    mover = next(i for i in followers if slot_of[i] == lost)
    assert refs.graph.pinning[mover] == 1.0  # (the lost slot heard the leader)


def test_keep_leaves_the_lost_drone_s_slot_empty():
    s = load_scenario(LOST)
    s = replace(s, formation=replace(s.formation, assign="keep"))
    refs = References(s)
    refs.lose(1, 600)
    np.testing.assert_array_equal(refs.shapes.slot_of, np.arange(len(s.drones)))
    assert not refs.shapes.blends


# ------------------------------------------------------------------------ the blends


def _blended_slots(s, t: np.ndarray, losses) -> np.ndarray:
    """The world-frame slot kinematics ``(T, N, 9)`` the module docstring states, exact
    at every time: the plan's point, plus the targets' world offsets, less what the
    blends under way have still to move."""
    slots = shapes.Slots(s)
    events = sorted([(st_, 0, c) for c, st_ in enumerate(slots.change_steps)]
                    + [(st_, 1, i) for st_, i in losses])
    rows = evaluate(s.trajectory, t)
    out = np.empty((t.size, len(s.drones), 9))
    alive, k = list(range(len(s.drones))), 0
    for j, tj in enumerate(t):
        while k < len(events) and events[k][0] * s.dt_s <= tj + 1e-12:
            step, kind, what = events[k]
            if kind == 0:
                slots.change(what, step, alive, s.leader_index)
            else:
                alive.remove(what)
                slots.regroup(step, alive, s.leader_index)
            k += 1
        heading = rows[j, T_HEADING:T_HEADING + 3]
        live = [b for b in slots.blends if tj < b.t0_s + b.duration_s]
        out[j] = rows[j, 0:9] + shapes.world_motion(slots.target, slots.frame, *heading)
        if live:
            out[j] -= shapes.remaining(live, tj, heading)
    return out


@pytest.mark.parametrize("frame, into", [("world", None), ("path", None),
                                         ("world", "path"), ("path", "world")])
def test_blended_slots_are_c2_through_overlapping_blends(frame, into):
    # A change on a lemniscate (into another frame, or not) and a loss (nearest) half-way
    # through its blend: both blends under way at once, in frames that turn or not.
    s = load_scenario(LOST)
    line = ((0.0, 0.0, 0.0), (0.0, 1.5, 0.0), (0.0, -1.5, 0.0), (0.0, 3.0, 0.0),
            (0.0, -3.0, 0.0), (0.0, 4.5, 0.0), (0.0, -4.5, 0.0))  # a line abreast
    change = ShapeChange(t_s=8.0, duration_s=6.0, offsets_m=line, frame=into)
    s = replace(s, trajectory=replace(s.trajectory, kind="lemniscate", radius_m=8.0,
                                      period_s=40.0, start_s=0.0, ramp_s=2.0),
                formation=replace(s.formation, frame=frame, changes=(change,)), losses=())
    losses = [(shapes.event_step(s, 11.0), 3)]
    dt = 1e-3
    t = np.arange(7.0, 18.0, dt)
    slots = _blended_slots(s, t, losses)
    # The jerk steps where a blend starts or ends (8 and 14 s, 11 and 16 s): a central
    # difference there errs by the step times dt, so those samples are left out.
    ends = np.array([8.0, 14.0, 11.0, 11.0 + s.formation.regroup_s])
    inner = np.abs(t[:, None] - ends).min(axis=1) > 3 * dt
    inner[:2] = inner[-2:] = False
    for i in (1, 2, 5):
        p, v, a = slots[:, i, 0:3], slots[:, i, 3:6], slots[:, i, 6:9]
        # central differences, O(dt^2 jerk'): well under a micrometre per second here
        np.testing.assert_allclose(np.gradient(p, dt, axis=0)[inner], v[inner], atol=2e-5)
        np.testing.assert_allclose(np.gradient(v, dt, axis=0)[inner], a[inner], atol=2e-4)
        for x, dx in ((p, v), (v, a)):  # nothing steps (C2): not at a blend's ends either
            assert np.abs(np.diff(x, axis=0)).max() <= 3.0 * dt * np.abs(dx).max() + 1e-12
    # the analysis' planned offsets are these slots less the plan's point
    off = world_offsets(s, t, losses)
    rows = evaluate(s.trajectory, t)
    np.testing.assert_allclose(slots[:, :, 0:3] - rows[:, None, 0:3],
                               off - off[:, [s.leader_index]], atol=1e-9)
    assert np.ptp(off[:, 5, 0]) > 3.0  # (drone 5 did move up)


def test_the_engine_flies_the_planned_slots_at_every_exchange():
    # Decentralised drones fly their slots: their references at each exchange (the
    # logged samples, 50 Hz) are the plan's point plus the analysis' planned offsets.
    lost = load_scenario(LOST)
    turning = replace(  # on a circle, from the world frame into the path frame and back
        lost, trajectory=replace(lost.trajectory, kind="circle", radius_m=10.0,
                                 period_s=30.0, start_s=2.0, ramp_s=3.0),
        formation=replace(lost.formation, changes=tuple(
            ShapeChange(t_s=t0, duration_s=4.0, offsets_m=tuple(d.offset_m for d in lost.drones),
                        frame=f) for t0, f in ((6.0, "path"), (16.0, "world")))))
    for s in (load_scenario(SWAP), lost, turning):
        s = replace(s, formation=replace(s.formation, safety="none"))
        r = simulate(s, coupling="decentralised")
        t = r.logs.t
        off = world_offsets(s, t)
        plan = evaluate(s.trajectory, t)[:, None, 0:3]
        alive = np.isfinite(r.logs.reference[:, :, 0])
        want = (plan + off - off[:, [s.leader_index]])[alive]
        np.testing.assert_allclose(r.logs.reference[alive], want, atol=1e-9)
        assert (~alive).any() == bool(s.losses)


def test_a_loss_ends_the_drone_s_logs_and_a_follower_closes_in():
    s = load_scenario(LOST)
    s = replace(s, formation=replace(s.formation, safety="none"))
    r = simulate(s)
    lost = [s.drone_ids.index(q.drone) for q in s.losses]
    for q, i in zip(s.losses, lost, strict=True):
        gone = r.logs.t >= q.t_s - 1e-9
        assert np.isnan(r.logs.state[gone, i]).all() and np.isfinite(r.logs.state[~gone, i]).all()
    kinds = [e["kind"] for e in r.events]
    assert kinds.count("drone_lost") == 2 and kinds.count("slots") == 2
    # after the losses every slot of the first five is flown, within 5 cm at the end
    err = formation_errors(s, r.logs.t, r.logs.state[:, :, 0:3], r.leader)
    assert np.nanmax(err[-1]) < 0.05


# ------------------------------------------------------------------------ the loader


BASE = """
name = "x"
duration_s = 4.0
[[drone]]
id = 0
[[drone]]
id = 1
offset_m = [-1.0, 1.0, 0.0]
[[drone]]
id = 2
offset_m = [-1.0, -1.0, 0.0]
[formation]
edges = [[1, 0], [2, 0]]
"""


@pytest.mark.parametrize("extra, message", [
    ("[[formation.change]]\nt_s = 1.0\nduration_s = 1.0\noffsets = [[0, 0, 0]]",
     r"formation.change\[0\].offsets: expected 3 offsets"),
    ("[[formation.change]]\nt_s = 1.0\nduration_s = 0.0\noffsets = [[0,0,0],[0,1,0],[0,2,0]]",
     r"formation.change\[0\].duration_s: must be > 0"),
    ("[[formation.change]]\nt_s = 1.0\nduration_s = 1.0\noffsets = [[0,0,0],[0,1,0],[0,2,0]]"
     "\nedges = [[1, 0]]", r"formation.change\[0\].edges: followers \[2\] cannot reach"),
    ("[[formation.change]]\nt_s = 1.0\nduration_s = 1.0\noffsets = [[0,0,0],[0,1,0],[0,2,0]]"
     "\nedges = [[1, 7]]", r"formation.change\[0\].edges\[0\]: 7 is not a drone id"),
    ("[[formation.change]]\nt_s = 2.0\nduration_s = 1.0\noffsets = [[0,0,0],[0,1,0],[0,2,0]]"
     "\n[[formation.change]]\nt_s = 1.0\nduration_s = 1.0\noffsets = [[0,0,0],[0,1,0],[0,2,0]]",
     r"formation.change\[1\].t_s: 1 s is before"),
    ("[[loss]]\nt_s = 1.0\ndrone = 9", r"loss\[0\].drone: 9 is not a drone id"),
    ("[[loss]]\nt_s = 1.0\ndrone = 1\n[[loss]]\nt_s = 2.0\ndrone = 1",
     r"loss\[1\].drone: drone 1 is lost twice"),
    ("[[loss]]\nt_s = 4.0\ndrone = 1", r"loss\[0\].t_s: 4 s is not within the run"),
])
def test_bad_changes_and_losses_name_the_key(extra, message):
    text = BASE + "\n" + extra
    with pytest.raises(ScenarioError, match=message):
        parse_scenario(text, "f.toml")


def test_the_safety_radius_must_exceed_the_separation():
    with pytest.raises(ScenarioError, match=r"formation\.safety_radius_m: 0\.4 m must be more"):
        parse_scenario(BASE + 'safety = "cbf"\nsafety_radius_m = 0.4\n', "f.toml")


def test_changes_and_losses_round_trip_through_toml():
    s = load_scenario(SWAP)
    s = replace(s, losses=(Loss(t_s=3.0, drone=4),))
    assert parse_scenario(scenario_to_toml(s)) == s
    assert s.formation.changes and s.formation.changes[0].edges is None


# ------------------------------------------------------------------------ safety


def _with_safety(s, safety: str):
    return replace(s, formation=replace(s.formation, safety=safety))


def _closest(state: np.ndarray) -> float:
    """The closest two drones came over logged states ``(T, N, 12)`` [m] (NaN rows: a
    drone gone)."""
    p = state[:, :, 0:3]
    d = np.linalg.norm(p[:, :, None] - p[:, None], axis=-1)
    d[:, np.arange(p.shape[1]), np.arange(p.shape[1])] = np.inf
    return float(np.nanmin(d))


SEPARATION_TOL_M = 0.02  # the barrier holds the sampled, lagged drones to within this


def test_crossing_paths_collide_without_the_filter_and_keep_apart_with_it():
    s = load_scenario(SWAP)
    assert s.formation.min_separation_m == 0.5
    bare = simulate(_with_safety(s, "none"))
    assert _closest(bare.logs.state) < 0.3 or bare.crashes
    safe = simulate(s)
    assert _closest(safe.logs.state) >= s.formation.min_separation_m - SEPARATION_TOL_M
    assert safe.safety is not None and safe.safety["changed"] > 0
    assert safe.safety["drones"].keys() == {str(i) for i in s.drone_ids}
    assert not safe.crashes


# The scenarios whose point is to bring drones close (the filter's own); on every other
# the drones stay well apart, and the filter must cost nothing there.
CLOSE_BY_DESIGN = {"reconfigure_swap", "replace_lost"}


@pytest.mark.slow
def test_the_filter_costs_nothing_where_nobody_is_close():
    from swarm.analysis.report import run_metrics
    from swarm.scenario import shipped_scenarios
    for name, path in shipped_scenarios().items():
        s = load_scenario(path)
        if len(s.drones) < 2 or name in CLOSE_BY_DESIGN:
            continue
        bare, safe = (run_metrics(simulate(_with_safety(s, k))) for k in ("none", "cbf"))
        a, b = (m["swarm"]["rms_formation_error_m"] for m in (bare, safe))
        assert abs(b - a) < 0.05 * a, name
        assert safe["safety"]["changed"] == 0 and safe["safety"]["fallbacks"] == 0, name


def test_the_analysis_reads_the_losses_a_run_recorded():
    """A loss the run saw (a fault, not a [[loss]]) re-assigns the planned slots as a
    scripted one does: from the run's events, at the earliest time any drone saw it."""
    from swarm.analysis.rundir import losses_of
    s = load_scenario(LOST)
    bare = replace(s, losses=())
    events = [{"kind": "drone_lost", "t": 12.5, "drone_id": 1, "source": "drone 3"},
              {"kind": "drone_lost", "t": 12.0, "drone_id": 1},  # (the launcher's)
              {"kind": "leader_change", "t": 3.0, "drone_id": 2}, {"kind": "stop", "t": 40.0}]
    seen = losses_of(bare, events)
    assert seen == [(shapes.event_step(s, 12.0), 1)]
    t = np.arange(0.0, 40.0, 0.5)
    np.testing.assert_array_equal(world_offsets(bare, t, seen),
                                  world_offsets(replace(s, losses=s.losses[:1]), t))
    assert np.abs(world_offsets(bare, t, seen) - world_offsets(bare, t)).max() > 1.0
