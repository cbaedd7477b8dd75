"""The formation's shape over a run: ``[[formation.change]]``, and who flies which slot.

A shape is a list of slots, one per drone of the scenario in its ``[[drone]]`` order: the
drones' ``offset_m`` at the start, a change's ``offsets`` after it. Drone ``i`` flies
slot ``slot_of[i]``; its offset from the plan's point is that slot less the slot listed
for the scenario's leader (so the leader, on its own slot, flies the plan). Its target
moves at an *event*, at an exchange tick:

- a shape change, at the first exchange at or after its ``t_s``: the new shape's slots;
- a loss under ``formation.assign = "nearest"``: the same shape, the slots re-assigned
  among the drones left.

With ``assign = "keep"`` each drone flies the slot listed for it (a lost drone's slot
stays empty) and the graph stays between drones. With ``"nearest"`` the leader flies the
lead slot (the one listed for the scenario's leader: a successor moves up to it), and the
``M - 1`` followers left fill the first ``M - 1`` other slots in list order, assigned by
:func:`nearest` so that the total distance from their targets to their new slots is
least (:func:`scipy.optimize.linear_sum_assignment`); the graph's edges are then read
between slots (:func:`swarm.formation.consensus.slot_graph`), so a drone that moves up
listens to whom its new slot listens. Every drone computes the same assignment from
what it knows: the scenario, and who was lost when.

An event moves drone ``i``'s target by ``Delta_k``, blended in over ``T_k`` from the
event's time ``t_k`` with the detours' quintic smoothstep ``s``
(:func:`swarm.formation.detour.smoothstep`); blends that overlap add up, so the offset
is C2 whatever the events::

    delta_i(t)   = target_i - sum_k (1 - s(u_k)) Delta_ik,     u_k = (t - t_k) / T_k
    delta_i'(t)  = sum_k s'(u_k) Delta_ik / T_k
    delta_i''(t) = sum_k s''(u_k) Delta_ik / T_k^2

In the path frame the offset turns with the heading ``h`` (rate ``w``, ``al``), so the
blend's part ``e = delta - base`` (``base``: the offset before the blends still under
way, which :func:`swarm.formation.slots.turned_kernel` turns exactly) moves in the world as::

    B   = R e
    B'  = R e' + w J R e
    B'' = R e'' + 2 w J R e' + al J R e - w^2 (R e)_h

(:func:`turned_deviation`; in the world frame ``B = e``). The engines fly ``B`` as a
deviation from the slot, held at constant acceleration over a chunk, as they fly a
detour (:mod:`swarm.formation.references`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from swarm.formation.detour import smoothstep
from swarm.scenario import Scenario


def nearest(current: np.ndarray, slots: np.ndarray) -> np.ndarray:
    """For drones whose targets are ``current (F, 3)`` [m], the slots ``slots (S, 3)``
    (``S >= F``) they take, ``(F,)`` indices into ``slots``, with the least sum of the
    distances flown: ``sum_f |slots[a_f] - current[f]|``."""
    if current.shape[0] == 0:
        return np.zeros(0, dtype=np.int64)
    cost = np.linalg.norm(current[:, None, :] - slots[None, :, :], axis=-1)
    rows, cols = linear_sum_assignment(cost)
    out = np.empty(current.shape[0], dtype=np.int64)
    out[rows] = cols
    return out


@dataclass(frozen=True)
class Blend:
    """One event's move of every drone's target: ``delta (N, 3)`` [m] blended in over
    ``duration_s`` from ``t0_s``."""

    t0_s: float  # [s]
    duration_s: float  # [s]
    delta: np.ndarray  # (N, 3) [m]


def blend_part(blends: list[Blend], t: np.ndarray, n: int) -> np.ndarray:
    """The blends' part of the offsets at times ``t (T,)``: ``(T, N, 9)`` ``[e, e',
    e'']`` with ``e = sum_k s(u_k) Delta_k`` and its time derivatives (the module
    docstring's sums)."""
    t = np.asarray(t, dtype=np.float64)
    out = np.zeros((t.size, n, 9))
    for b in blends:
        s, ds, dds = smoothstep((t - b.t0_s) / b.duration_s)
        out[:, :, 0:3] += s[:, None, None] * b.delta
        out[:, :, 3:6] += (ds / b.duration_s)[:, None, None] * b.delta
        out[:, :, 6:9] += (dds / (b.duration_s * b.duration_s))[:, None, None] * b.delta
    return out


def turned_deviation(e: np.ndarray, h: float, w: float, al: float) -> np.ndarray:
    """The world-frame deviation ``[B, B', B''] (N, 9)`` of a body-frame offset part
    ``e (N, 9)`` ``[e, e', e'']`` in a frame at heading ``h`` [rad] turning at ``w``
    [rad/s] and ``al`` [rad/s^2] (the module docstring's formula)."""
    if h == 0.0 and w == 0.0 and al == 0.0:
        return np.array(e, dtype=np.float64)
    ch, sh = np.cos(h), np.sin(h)

    def turn(v: np.ndarray) -> np.ndarray:
        out = np.empty_like(v)
        out[:, 0] = ch * v[:, 0] - sh * v[:, 1]
        out[:, 1] = sh * v[:, 0] + ch * v[:, 1]
        out[:, 2] = v[:, 2]
        return out

    def perp(v: np.ndarray) -> np.ndarray:  # J v, horizontal
        return np.stack([-v[:, 1], v[:, 0], np.zeros(v.shape[0])], axis=1)

    re, re1 = turn(e[:, 0:3]), turn(e[:, 3:6])
    horizontal = re * np.array([1.0, 1.0, 0.0])
    out = np.empty_like(e)
    out[:, 0:3] = re
    out[:, 3:6] = re1 + w * perp(re)
    out[:, 6:9] = turn(e[:, 6:9]) + 2.0 * w * perp(re1) + al * perp(re) - w * w * horizontal
    return out


def event_step(scenario: Scenario, t_s: float) -> int:
    """The exchange tick at which something the scenario schedules at ``t_s`` happens:
    the first at or after it."""
    every = scenario.comm_every
    return -(-round(t_s / scenario.dt_s - 1e-9) // every) * every


@dataclass
class Slots:
    """Who flies which slot, and where each target is headed (mutable: events move
    them). ``lost`` and ``leader`` are the caller's (the references' graph)."""

    scenario: Scenario
    shape: np.ndarray = field(init=False)  # (N, 3) the current shape's listed slots [m]
    slot_of: np.ndarray = field(init=False)  # (N,) the slot each drone flies
    target: np.ndarray = field(init=False)  # (N, 3) each drone's target offset [m]
    blends: list[Blend] = field(default_factory=list)  # the events' blends under way
    changes_done: int = 0  # how many of the scenario's changes have begun
    # Every assignment made, ``(time [s], {drone index: slot})`` for the drones flying
    # then: what a run records (each drone of a launch its own, so that they compare).
    assigned: list[tuple[float, dict[int, int]]] = field(default_factory=list)

    def __post_init__(self) -> None:
        s = self.scenario
        self.shape = np.array([d.offset_m for d in s.drones], dtype=np.float64)
        self.slot_of = np.arange(len(s.drones))
        self.target = self._offsets()
        self.change_steps = [event_step(s, c.t_s) for c in s.formation.changes]

    def _offsets(self) -> np.ndarray:
        """Each drone's offset from the plan's point in the current shape and
        assignment ``(N, 3)``."""
        return self.shape[self.slot_of] - self.shape[self.scenario.leader_index]

    def due_changes(self, step: int) -> list[int]:
        """The changes that begin at or before exchange tick ``step`` and have not yet."""
        return [c for c in range(self.changes_done, len(self.change_steps))
                if self.change_steps[c] <= step]

    def change(self, c: int, step: int, alive: list[int], leader: int) -> None:
        """Begin change ``c`` at tick ``step``: its shape, its assignment, its blend."""
        ch = self.scenario.formation.changes[c]
        self.shape = np.array(ch.offsets_m, dtype=np.float64)
        self.slot_of = np.arange(len(self.scenario.drones))
        self.changes_done = c + 1
        self._move(step * self.scenario.dt_s, ch.duration_s, alive, leader)

    def regroup(self, step: int, alive: list[int], leader: int) -> None:
        """After a loss at tick ``step``: under ``assign = "nearest"`` the drones left
        take the slots anew (``formation.regroup_s``); under ``keep`` nothing moves."""
        f = self.scenario.formation
        if f.assign == "nearest":
            self._move(step * self.scenario.dt_s, f.regroup_s, alive, leader)

    def _move(self, t0: float, duration: float, alive: list[int], leader: int) -> None:
        """Assign the slots of the current shape (by ``formation.assign``; ``leader`` the
        drone that leads now) and blend
        every drone's target to its new one from ``t0`` [s] over ``duration`` [s]."""
        if self.scenario.formation.assign == "nearest":
            self.slot_of = self.slot_of.copy()
            followers = [i for i in alive if i != leader]
            mine = self.scenario.leader_index  # the lead slot
            free = [k for k in range(self.shape.shape[0]) if k != mine][:len(followers)]
            took = nearest(self.target[followers], self.shape[free] - self.shape[
                self.scenario.leader_index])
            self.slot_of[leader] = mine
            for f, k in zip(followers, took, strict=True):
                self.slot_of[f] = free[k]
        self.assigned.append((t0, {i: int(self.slot_of[i]) for i in alive}))
        new = self._offsets()
        delta = new - self.target
        self.target = new
        if np.any(delta != 0.0):
            self.blends.append(Blend(t0, duration, delta))

    def at(self, step: int) -> tuple[np.ndarray, np.ndarray]:
        """At tick ``step``: the offsets the blends under way start from ``(N, 3)`` (the
        slots' ``base``, what the references turn exactly) and the blends' part ``e (N,
        9)`` (:func:`blend_part`; zeros without one). A blend that has ended is folded
        into the base for good."""
        t = step * self.scenario.dt_s
        self.blends = [b for b in self.blends if t < b.t0_s + b.duration_s]
        n = len(self.scenario.drones)
        if not self.blends:
            return self.target, np.zeros((n, 9))
        base = self.target - sum((b.delta for b in self.blends), np.zeros((n, 3)))
        return base, blend_part(self.blends, np.array([t]), n)[0]


def successor(scenario: Scenario, lost: set[int], gone: int, n: int) -> int | None:
    """Who leads once the leader ``gone`` (an index) is lost, ``lost`` the indices lost
    before: the scenario's named successor if it is still there, else the lowest index
    left; None if nobody is."""
    named = scenario.formation.successor
    left = [i for i in range(n) if i not in lost and i != gone]
    if named != -1 and scenario.drone_ids.index(named) in left:
        return scenario.drone_ids.index(named)
    return min(left) if left else None


def scheduled_losses(scenario: Scenario) -> list[tuple[int, int]]:
    """The scenario's ``[[loss]]`` as ``(exchange tick, drone index)``, in tick order
    (ties in the order listed)."""
    ids = scenario.drone_ids
    return sorted(((event_step(scenario, q.t_s), ids.index(q.drone)) for q in scenario.losses),
                  key=lambda e: e[0])


def planned_offsets(scenario: Scenario, t: np.ndarray,
                    losses: list[tuple[int, int]] | None = None) -> np.ndarray:
    """Each drone's offset from the plan's point at times ``t (T,)`` ``(T, N, 3)`` [m]
    (body frame: in the path frame still to be turned by the heading), through the
    scenario's changes and the ``losses`` ``(tick, drone index)`` (default: its
    ``[[loss]]``), as the engines fly them."""
    t = np.asarray(t, dtype=np.float64)
    n = len(scenario.drones)
    slots = Slots(scenario)
    losses = scheduled_losses(scenario) if losses is None else sorted(losses,
                                                                     key=lambda e: e[0])
    events = sorted([(st, 0, c) for c, st in enumerate(slots.change_steps)]
                    + [(st, 1, i) for st, i in losses], key=lambda e: (e[0], e[1]))
    lost: set[int] = set()
    leader: int | None = scenario.leader_index
    history: list[Blend] = []
    out = np.empty((t.size, n, 3))
    edges = [st * scenario.dt_s for st, _, _ in events]
    start = 0
    for k in range(len(events) + 1):
        stop = t.size if k == len(events) else int(np.searchsorted(t, edges[k] - 1e-12))
        if stop > start:
            base = slots.target - sum((b.delta for b in history), np.zeros((n, 3)))
            out[start:stop] = base + blend_part(history, t[start:stop], n)[:, :, 0:3]
        start = max(start, stop)
        if k == len(events) or leader is None:
            continue
        step, kind, what = events[k]
        before = len(slots.blends)
        if kind == 0:
            slots.change(what, step, [i for i in range(n) if i not in lost], leader)
        elif what not in lost:
            if what == leader:
                leader = (None if scenario.formation.leader_loss == "hold"
                          or scenario.formation.plan == "leader"
                          else successor(scenario, lost, what, n))
            lost.add(what)
            if leader is not None:
                slots.regroup(step, [i for i in range(n) if i not in lost], leader)
        history += slots.blends[before:]
    return out
