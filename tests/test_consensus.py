"""Consensus: graph properties, and convergence at the rate the eigenvalues predict."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarm.formation.consensus import (
    Graph,
    GraphError,
    build_graph,
    consensus_matrix,
    hops,
    laplacian,
    talker_lists,
    talker_means,
    talker_weights,
    unreachable,
)
from swarm.scenario import (
    DroneSpec,
    Formation,
    ScenarioError,
    load_scenario,
    parse_scenario,
    scenario_path,
    shipped_scenarios,
)

CHAIN = """
name = "chain"
duration_s = 1.0
[formation]
leader = 0
edges = [[1, 0], [2, 1], [3, 2]]
[[drone]]
id = 0
[[drone]]
id = 1
offset_m = [-1.0, 0.0, 0.0]
[[drone]]
id = 2
offset_m = [-2.0, 0.0, 0.0]
[[drone]]
id = 3
offset_m = [-3.0, 0.0, 0.0]
"""


@settings(max_examples=50, deadline=None)
@given(st.integers(2, 8), st.integers(0, 10_000))
def test_laplacian_rows_sum_to_zero_and_a_connected_graph_has_one_zero_eigenvalue(n, seed):
    rng = np.random.default_rng(seed)
    a = np.triu((rng.random((n, n)) < 0.5).astype(float), 1)
    for i in range(n - 1):  # a path keeps it connected
        a[i, i + 1] = 1.0
    a = a + a.T
    lap = laplacian(a)
    np.testing.assert_allclose(lap.sum(axis=1), 0.0, atol=1e-12)
    eig = np.sort(np.linalg.eigvalsh(lap))
    assert abs(eig[0]) < 1e-9 and eig[1] > 1e-9  # exactly one zero eigenvalue
    assert np.all(eig > -1e-9)  # positive semi-definite


def test_pinned_consensus_matrix_is_hurwitz_when_everyone_reaches_the_leader():
    g = build_graph(parse_scenario(CHAIN))
    eig = np.linalg.eigvals(consensus_matrix(g))
    assert np.all(eig.real > 0)
    assert unreachable(g) == []


def test_a_follower_that_cannot_reach_the_leader_is_a_clear_error():
    text = CHAIN.replace("[2, 1], [3, 2]", "[2, 1], [3, 3]")
    with pytest.raises(ScenarioError,
                       match=r"c\.toml: formation\.edges: followers \[3\] cannot reach"):
        parse_scenario(text, "c.toml")
    g = build_graph(parse_scenario(CHAIN))
    cut = Graph(g.ids, g.leader, np.zeros_like(g.adjacency), g.pinning * 0, g.offsets)
    assert unreachable(cut) == [1, 2, 3]


def _references(g: Graph, p: np.ndarray, v: np.ndarray, heard=None):
    """The world-frame references of the consensus laws (module docstring): the slot
    ``delta_i`` plus the talkers' mean deviation from theirs, for positions ``(B, N, 3)``
    and velocities."""
    dev = np.concatenate([p - g.offsets, v], axis=-1)
    mean, has = talker_means(g, dev, heard)
    return mean[..., 0:3] + g.offsets, mean[..., 3:6], has


def test_references_put_each_follower_at_its_offset_from_its_neighbours():
    g = build_graph(parse_scenario(CHAIN))
    pos = np.array([[[5.0, 1.0, 2.0], [4.0, 1.0, 2.0], [3.0, 1.0, 2.0], [2.0, 1.0, 2.0]]])
    vel = np.tile([0.5, 0.0, 0.0], (1, 4, 1))
    ref_p, ref_v, has = _references(g, pos, vel)
    assert not has[0] and has[1:].all()
    np.testing.assert_allclose(ref_p[0, 1:], pos[0, 1:])  # in formation: stay put
    np.testing.assert_allclose(ref_v[0, 1:], vel[0, 1:])
    heard = np.array([True, False, True, True])  # drone 1 silent: drone 2 hears nobody
    _, _, has = _references(g, pos, vel, heard)
    assert not has[2] and has[1]
    assert hops(g).tolist() == [0, 1, 2, 3]


def test_hops_count_exchanges_from_the_leader_through_any_path():
    # 1 and 2 hear the leader, 3 hears 1 and 2, 4 hears only 3; 2 also hears 4 (a cycle).
    a = np.zeros((5, 5))
    a[3, 1] = a[3, 2] = a[4, 3] = a[2, 4] = 1.0
    g = Graph(tuple(range(5)), 0, a, np.array([0.0, 1.0, 1.0, 0.0, 0.0]), np.zeros((5, 3)))
    assert hops(g).tolist() == [0, 1, 1, 2, 3]
    assert hops(g.without(1)).tolist() == [0, -1, 1, 2, 3]


@pytest.mark.parametrize("law", ["pva", "pv"])
def test_pva_holds_a_formation_behind_an_accelerating_leader_and_pv_lags(law):
    # Double integrators with ideal inner loops, p'' = kp (r - p) + kd (r' - v) + r'',
    # start in formation behind a leader that accelerates (a_L = sin t, both axes). Under
    # pva a follower is told the acceleration to match (its talkers' commanded ones, here
    # from the previous step, dt), so the formation error stays at round-off plus O(dt);
    # under pv it lags by about a / kp.
    g = build_graph(parse_scenario(CHAIN.replace("[3, 2]]", "[3, 2], [2, 3]]")))
    kp, kd, dt, steps = 5.0, 5.0, 1e-3, 8000
    p, v = g.offsets.copy(), np.zeros((4, 3))
    a = np.zeros((4, 3))
    worst = 0.0
    for k in range(steps):
        t = k * dt
        a_lead = np.array([np.sin(t), np.cos(t) - 1.0, 0.0])
        dev = np.concatenate([p - g.offsets, v, a], axis=1)
        mean, has = talker_means(g, dev[None])
        r, rv, ra = mean[0, has, 0:3] + g.offsets[has], mean[0, has, 3:6], mean[0, has, 6:9]
        new = np.empty_like(a)
        new[0] = a_lead
        new[has] = kp * (r - p[has]) + kd * (rv - v[has]) + (ra if law == "pva" else 0.0)
        a = new
        v += dt * a
        p += dt * v
        worst = max(worst, np.abs(p - p[0] - g.offsets).max())
    if law == "pva":
        assert worst < 5e-3  # O(dt) from the one-step-old accelerations
    else:
        assert worst > 0.1  # a / kp = 1/5 m at the peaks, roughly


def test_formation_converges_at_the_rate_its_eigenvalues_predict():
    # Double integrators with ideal inner loops, p'' = kp (r - p) + kd (r' - v), make the
    # formation error xi obey xi'' = -kp Lt xi - kd Lt xi' (module docstring): check the
    # references produce exactly that system, and that its modes are s^2 + kd l s + kp l.
    from scipy.linalg import expm

    g = build_graph(parse_scenario(CHAIN.replace("[3, 2]]", "[3, 2], [1, 3]]")))
    kp, kd, dt, steps = 5.0, 5.0, 1e-4, 30000
    lt = consensus_matrix(g)
    f = lt.shape[0]
    m = np.block([[np.zeros((f, f)), np.eye(f)], [-kp * lt, -kd * lt]])
    expected = np.concatenate([np.roots([1.0, kd * x, kp * x]) for x in np.linalg.eigvals(lt)])
    got = np.linalg.eigvals(m)
    for e in expected:
        assert np.min(np.abs(got - e)) < 1e-6
    xi0 = np.array([[0.3, 0.5, 0.0], [-0.2, 0.1, 0.4], [0.5, 0.0, -0.3]])
    p = g.offsets.copy()
    p[1:] += xi0
    v = np.zeros_like(p)
    for _ in range(steps):  # semi-implicit Euler, O(dt)
        rp, rv, has = _references(g, p[None], v[None])
        a = np.zeros_like(p)
        a[has] = kp * (rp[0, has] - p[has]) + kd * (rv[0, has] - v[has])
        v += dt * a
        p += dt * v
    xi = expm(m * steps * dt) @ np.concatenate([xi0, np.zeros_like(xi0)])
    np.testing.assert_allclose(p[1:] - g.offsets[1:], xi[:f], atol=2e-3 * np.abs(xi0).max())
    # ... and the error decays no slower than the slowest mode says.
    slowest = max(r.real for r in expected)
    assert slowest < 0
    assert np.linalg.norm(xi[:f]) < 5 * np.exp(slowest * steps * dt) * np.linalg.norm(xi0)


def test_losing_the_leader_hands_the_pinning_to_the_successor():
    a = np.zeros((3, 3))
    a[2, 1] = 1.0
    g = Graph((0, 1, 2), 0, a, np.array([0.0, 1.0, 0.0]), np.zeros((3, 3)))
    h = g.without(0, successor=1)
    assert h.leader == 1 and h.pinning[2] == 1.0 and h.pinning[1] == 0.0
    assert not h.adjacency.any()
    with pytest.raises(GraphError):
        g.without(0)
    assert DroneSpec(id=1).offset_m == (0.0, 0.0, 0.0) and Formation().leader == 0


def test_talkers_listeners_neighbours_and_the_topology():
    from dataclasses import replace

    from swarm.formation.consensus import build_graph, listeners, neighbours, talkers
    from swarm.link.launch import choose_topology
    from swarm.scenario import load_scenario

    v7 = load_scenario(Path(__file__).resolve().parents[1] / "scenarios" / "v7_lemniscate.toml")
    g = build_graph(v7)
    near = [neighbours(g, i) for i in range(g.n)]
    assert all((j in near[i]) == (i in near[j]) for i in range(g.n) for j in range(g.n))
    # Talkers are whom a reference reads; listeners the transpose; neighbours both.
    talk = [talkers(g, i) for i in range(g.n)]
    assert talk[v7.leader_index] == set()
    assert all(talk[i] == {v7.drone_ids.index(b) for a, b in v7.formation.edges
                           if a == v7.drone_ids[i]} for i in g.followers())
    assert all(listeners(g, j) == {i for i in range(g.n) if j in talk[i]} for j in range(g.n))
    assert all(near[i] == talk[i] | listeners(g, i) for i in range(g.n))
    assert near[v7.leader_index] == {v7.drone_ids.index(1), v7.drone_ids.index(2)}
    assert choose_topology(v7) == "mesh" and choose_topology(v7, "star") == "star"
    ids = v7.drone_ids
    everyone = replace(v7, formation=Formation(
        leader=ids[0], edges=tuple((a, b) for a in ids[1:] for b in ids if a != b)))
    assert all(len(neighbours(build_graph(everyone), i)) == len(ids) - 1
               for i in range(len(ids)))
    assert choose_topology(everyone) == "star"


@pytest.mark.parametrize("name", shipped_scenarios())
def test_a_drone_s_own_talker_row_is_its_row_of_the_whole_lists(name):
    """``talker_weights`` (a drone process's: its row alone) gives, to the bit, row
    ``i`` of ``talker_lists`` (the in-process engine's), for every graph a shipped
    scenario has after any one loss, every drone hearing all or a random few."""
    g = build_graph(load_scenario(scenario_path(name)))
    rng = np.random.default_rng(7)
    for graph in [g, *(g.without(i) for i in range(g.n) if i != g.leader)]:
        for heard in [None, *(tuple(bool(b) for b in rng.random(g.n) < 0.7)
                              for _ in range(4))]:
            start, talker, weight = talker_lists(graph, heard)
            for i in range(g.n):
                js, wi = talker_weights(graph, i, heard)
                lo, hi = start[i], start[i + 1]
                assert np.array_equal(js, talker[lo:hi]) and np.array_equal(
                    wi, weight[lo:hi]), (name, i, heard)
