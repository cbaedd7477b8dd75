"""Leader-following second-order consensus: the graph, and the weighted means over it.

Drone ``i`` (a follower) hears its in-neighbours ``j`` (``a_ij = 1``) and, if pinned
(``g_i = 1``), the leader ``L``: its talkers, weighted ``w_ij = a_ij / d_i`` (the
leader's ``g_i / d_i``) with ``d_i = sum_j a_ij + g_i``. With ``S_j`` the slot of drone
``j`` on the plan (:mod:`swarm.formation.slots`; ``S_i - S_j`` is the offset of ``i`` from ``j``,
turned with the path in the path frame) its reference is the weighted mean of where
its talkers say it should be. The ``pva`` law (consensus tracking with a moving leader,
Ren and Beard) uses their positions, velocities and commanded accelerations::

    r_i   = S_i   + sum_j w_ij (p_j - S_j)
    r_i'  = S_i'  + sum_j w_ij (v_j - S_j')
    r_i'' = S_i'' + sum_j w_ij (a_j - S_j'')

so that in the world frame ``r_i'' = sum_j w_ij a_j``; the outer loop closes
``a_i = kp (r_i - p_i) + kd (r_i' - v_i) + r_i''``. The ``pv`` law (before schema 2) has
no acceleration: ``r_i'' = 0``. With ideal inner loops and a steady leader the formation
error ``xi_i = p_i - S_i - (p_L - S_L)`` obeys ``xi'' = -kp Lt xi - kd Lt xi'`` under
either law, with ``Lt = D^-1 (L + G)`` (``L`` the followers' Laplacian, ``G`` the
pinning): each eigenvalue ``lambda`` of ``Lt`` gives the mode
``s^2 + kd lambda s + kp lambda``, stable whenever every follower can reach the leader.
Under ``pva`` a leader that accelerates drives no formation error at all: each follower
is told the acceleration it must match, instead of learning it from its own lag.

States are exchanged at ``comm_hz``. Between exchanges (``tau`` after one) ``pva``
predicts each talker to move as its slot does, with its deviation from the slot
extrapolated at constant acceleration, ``D + D' tau + D'' tau^2 / 2``; ``pv`` moves the
reference with its held velocity. The engines build references from the same edge
lists (:func:`talker_lists`: all of them in-process, :func:`talker_weights` a drone
process's own) and the same sum (:func:`weighted_sum`), so both compute the same
numbers.
"""

from __future__ import annotations

import functools
import typing
from dataclasses import dataclass
from typing import Literal

import numba
import numpy as np

from swarm.scenario import Formation, Scenario, unreachable_followers

Coupling = Literal["consensus", "decentralised"]
COUPLINGS: tuple[Coupling, ...] = typing.get_args(Coupling)
"""How followers get their references: from consensus over the graph, or each its own
slot on the plan (decentralised)."""


class GraphError(ValueError):
    """A communication graph that cannot hold a leader-following formation."""


@dataclass(frozen=True, eq=False)  # identity semantics: hashable, cacheable
class Graph:
    """The formation graph over drone indices ``0..N-1`` (scenario order)."""

    ids: tuple[int, ...]  # drone id of each index
    leader: int  # index of the drone that follows the trajectory
    adjacency: np.ndarray  # (N, N) a[i, j] = 1 if i listens to j
    pinning: np.ndarray  # (N,) 1 if i hears the leader
    offsets: np.ndarray  # (N, 3) formation offsets [m]

    @property
    def n(self) -> int:
        return len(self.ids)

    def followers(self) -> list[int]:
        return [i for i in range(self.n) if i != self.leader]

    @functools.cached_property
    def follower_index(self) -> np.ndarray:
        """:meth:`followers` as a read-only int64 array (what kernels take)."""
        out = np.array(self.followers(), dtype=np.int64)
        out.flags.writeable = False
        return out

    def without(self, index: int, successor: int | None = None) -> Graph:
        """The graph once drone ``index`` is lost.

        Its edges go. If it was the leader, ``successor`` (an index) takes over: it
        stops listening, and whoever listened to the old leader listens to it.
        """
        a = self.adjacency.copy()
        g = self.pinning.copy()
        leader = self.leader
        if index == self.leader:
            if successor is None or successor == index:
                raise GraphError("the leader was lost and no successor was named")
            leader = successor
            # Who heard the old leader or the successor now hears the new leader.
            g = np.maximum(g, a[:, successor])
            g[successor] = 0.0
            a[successor, :] = 0.0
            a[:, successor] = 0.0
        a[index, :] = 0.0
        a[:, index] = 0.0
        g[index] = 0.0
        return Graph(self.ids, leader, a, g, self.offsets)


def talkers(graph: Graph, index: int) -> set[int]:
    """Whose states drone ``index``'s reference reads: its in-neighbours, and the leader
    if pinned; none for the leader, which follows the trajectory."""
    w, _ = weights(graph, None)
    return {int(j) for j in np.flatnonzero(w[index])}


def listeners(graph: Graph, index: int) -> set[int]:
    """Whose references read drone ``index``'s state (those it is a talker of)."""
    w, _ = weights(graph, None)
    return {int(j) for j in np.flatnonzero(w[:, index])}


def neighbours(graph: Graph, index: int) -> set[int]:
    """Whom drone ``index`` exchanges states with: its talkers and its listeners."""
    return talkers(graph, index) | listeners(graph, index)


def build_graph(scenario: Scenario) -> Graph:
    """The scenario's formation graph over drone indices."""
    ids = scenario.drone_ids
    f = scenario.formation
    # The scenario has checked that every follower reaches the leader.
    return graph_of(scenario, [(ids.index(a), ids.index(b)) for a, b in f.edges],
                    [ids.index(i) for i in f.pinned], scenario.leader_index)


def graph_of(scenario: Scenario, edges: list[tuple[int, int]], pinned: list[int],
             leader: int) -> Graph:
    """The graph over ``scenario``'s drone indices with these ``edges`` ``(listener,
    talker)`` and ``pinned`` followers (indices), led by ``leader``: an edge to the
    leader pins its listener."""
    n = len(scenario.drones)
    a = np.zeros((n, n))
    g = np.zeros(n)
    for i, j in edges:
        if j == leader:
            g[i] = 1.0
        elif i != leader:
            a[i, j] = 1.0
    for i in pinned:
        if i != leader:
            g[i] = 1.0
    offsets = np.array([d.offset_m for d in scenario.drones], dtype=np.float64)
    return Graph(scenario.drone_ids, leader, a, g, offsets)


def slot_graph(scenario: Scenario, f: Formation, slot_of: dict[int, int], leader: int) -> Graph:
    """The graph of formation ``f``'s edges read between *slots* (``[listener, talker]``
    ids as the slots listed for those drones), over the drones that fly them now:
    ``slot_of`` maps each drone (index) still flying to its slot. An edge to an empty
    slot goes, and a follower left with no path to the ``leader`` (index) hears it
    directly (is pinned): what ``formation.assign = "nearest"`` flies."""
    ids = scenario.drone_ids
    who = {k: i for i, k in slot_of.items()}
    edges = [(who[ids.index(a)], who[ids.index(b)]) for a, b in f.edges
             if ids.index(a) in who and ids.index(b) in who]
    pinned = [who[ids.index(p)] for p in f.pinned if ids.index(p) in who]
    g = graph_of(scenario, edges, pinned, leader)
    heard_by: dict[int, set[int]] = {i: set() for i in slot_of}
    for i, j in edges:
        if j in heard_by:
            heard_by[j].add(i)
    heard_by[leader] |= {i for i in slot_of if g.pinning[i]}
    reached, frontier = {leader}, [leader]
    while frontier:
        for i in heard_by[frontier.pop()] - reached:
            reached.add(i)
            frontier.append(i)
    for i in slot_of:
        if i not in reached:
            g.pinning[i] = 1.0
    return g


def laplacian(adjacency: np.ndarray) -> np.ndarray:
    """Graph Laplacian ``D - A`` of a directed adjacency ``(N, N)`` (in-degree)."""
    a = np.asarray(adjacency, dtype=np.float64)
    return np.diag(a.sum(axis=1)) - a


def consensus_matrix(graph: Graph) -> np.ndarray:
    """``Lt = D^-1 (L + G)`` over the followers ``(F, F)``, the matrix whose eigenvalues
    set the formation's convergence rates."""
    f = graph.followers()
    a = graph.adjacency[np.ix_(f, f)]
    gpin = graph.pinning[f]
    d = a.sum(axis=1) + gpin
    return (laplacian(a) + np.diag(gpin)) / d[:, None]


def unreachable(graph: Graph) -> list[int]:
    """Follower indices with no directed path from the leader (information flow)."""
    n = graph.n
    f = Formation(leader=graph.leader,
                  edges=tuple((i, j) for i in range(n) for j in range(n)
                              if graph.adjacency[i, j] and j != graph.leader),
                  pinned=tuple(int(i) for i in np.flatnonzero(graph.pinning)))
    return unreachable_followers(f, list(range(n)))


@functools.lru_cache(maxsize=64)
def weights(graph: Graph, heard: tuple[bool, ...] | None) -> tuple[np.ndarray, np.ndarray]:
    """Row-normalised weights ``(N, N)`` of whom each follower averages, and which rows
    have anyone to average (cached: a graph changes only when a drone is lost)."""
    w = graph.adjacency.copy()
    w[:, graph.leader] += graph.pinning
    w[graph.leader] = 0.0  # the leader follows the trajectory, not the others
    if heard is not None:
        w[:, ~np.array(heard)] = 0.0
    total = w.sum(axis=1)
    has = total > 0
    w[has] /= total[has, None]
    w.flags.writeable = False
    has.flags.writeable = False
    return w, has


@functools.lru_cache(maxsize=4096)
def talker_weights(graph: Graph, index: int, heard: tuple[bool, ...] | None = None,
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Whom follower ``index`` averages among those ``heard``, and with what weights:
    ``(indices (K,), weights (K,))``, empty if nobody: its row of :func:`talker_means`
    to the bit (what a drone process needs, reading only its talkers' states;
    read-only). Its own row alone, cached by drone: a shard's drones each hear their own
    talkers, one ``heard`` each, which :func:`weights`' ``(N, N)`` cache does not hold
    for a hundred of them."""
    row = graph.adjacency[index].astype(np.float64, copy=True)
    if index == graph.leader:
        row[:] = 0.0
    else:
        row[graph.leader] += graph.pinning[index]
    if heard is not None:
        row[~np.array(heard)] = 0.0
    total = row.sum()  # (of 0s and 1s: exact, in any order, as weights' is)
    talker = np.flatnonzero(row).astype(np.int64)
    weight = row[talker] / total if talker.size else np.empty(0)
    talker.flags.writeable = False
    weight.flags.writeable = False
    return talker, weight


def talker_means(graph: Graph, values: np.ndarray, heard: np.ndarray | None = None,
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Each follower's weighted mean of its talkers' values.

    Args:
        graph: the current graph (lost drones already removed).
        values: ``(B, N, K)`` per drone, e.g. deviations from the slots as last exchanged.
        heard: ``(N,)`` bool, whose states are fresh (real-time mode); default all.

    Returns:
        ``(means (B, N, K), has (N,) bool)``; rows of the leader and of followers that
        hear nobody are NaN with ``has`` False (the caller holds what it had). Only a
        follower's talkers' rows are read: others may be NaN (not heard, lost).
    """
    key = None if heard is None else tuple(heard.tolist())
    start, talker, weight = talker_lists(graph, key)
    values = np.ascontiguousarray(values, dtype=np.float64)
    out = np.empty(values.shape)
    means_kernel(start, talker, weight, values, out)
    return out, weights(graph, key)[1]


@functools.lru_cache(maxsize=64)
def talker_lists(graph: Graph, heard: tuple[bool, ...] | None = None,
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`weights` as lists: follower ``i``'s talkers are ``talker[start[i]:
    start[i + 1]]`` (in index order) with ``weight`` likewise, so that a mean costs its
    edges, not ``N`` per follower."""
    w, _ = weights(graph, heard)
    rows, cols = np.nonzero(w)
    lists = (np.searchsorted(rows, np.arange(graph.n + 1)).astype(np.int64),
             cols.astype(np.int64), np.ascontiguousarray(w[rows, cols]))
    for a in lists:
        a.flags.writeable = False  # (cached: shared by every caller)
    return lists


@numba.njit(cache=True)
def weighted_sum(weight: np.ndarray, index: np.ndarray, rows: np.ndarray,
                 out: np.ndarray) -> None:
    """``out (K,) = sum_t weight[t] rows[index[t]]``, in order: the one sum of talkers'
    values that both engines run (:func:`talker_means` in-process, a drone process's
    :meth:`swarm.formation.references.References.row`), so that they agree to the bit."""
    for k in range(out.shape[0]):
        acc = 0.0
        for t in range(weight.shape[0]):
            acc += weight[t] * rows[index[t], k]
        out[k] = acc


@numba.njit(cache=True)
def means_kernel(start, talker, weight, values, out):
    """:func:`talker_means` on :func:`talker_lists`: ``out (B, N, K)`` from ``values
    (B, N, K)``."""
    for b in range(values.shape[0]):
        for i in range(values.shape[1]):
            lo, hi = start[i], start[i + 1]
            if lo == hi:
                out[b, i, :] = np.nan
            else:
                weighted_sum(weight[lo:hi], talker[lo:hi], values[b], out[b, i])


def hops(graph: Graph) -> np.ndarray:
    """Each drone's graph distance from the leader ``(N,)``: how many exchanges the
    leader's state takes to reach it along talker edges (0 for the leader, -1 if never)."""
    w, _ = weights(graph, None)
    out = np.full(graph.n, -1)
    out[graph.leader] = 0
    frontier, level = [graph.leader], 0
    while frontier:
        level += 1
        nxt = [int(i) for i in np.flatnonzero((w[:, frontier] > 0).any(axis=1))
               if out[i] < 0]
        out[nxt] = level
        frontier = nxt
    return out
