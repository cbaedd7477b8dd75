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

An event moves drone ``i``'s target from ``old_i`` (a body offset in its frame) to
``new_i`` (in the event's frame: a change may name another, ``world`` or ``path``),
blended in over ``T_k`` from the event's time ``t_k`` with the detours' quintic
smoothstep ``s`` (:func:`swarm.formation.detour.smoothstep`). With ``W(v, f)`` the world
offset of body offset ``v`` in frame ``f`` (``v`` in the world frame, ``R(h) v`` in the
path frame, ``h`` the plan's heading) and ``D_ik = W(new_ik) - W(old_ik)``, drone ``i``'s
world offset is::

    o_i(t) = W(target_i, frame) - sum_k (1 - s(u_k)) D_ik,      u_k = (t - t_k) / T_k

Blends that overlap add up, and each term is C2 (``s'`` and ``s''`` vanish at both ends),
so the offset is C2 whatever the events. Its derivatives take the rotating frame's terms
of ``W`` (with ``w = h'``, ``al = h''``, ``J`` the quarter turn about z)::

    W' = w J R v,   W'' = al J R v - w^2 (R v)_h      (path frame; 0 in the world frame)
    ((1 - s) D)'  = -s' D / T + (1 - s) D'
    ((1 - s) D)'' = -s'' D / T^2 - 2 s' D' / T + (1 - s) D''

The engines fly ``W(target)`` as the slot's offset, turned exactly at every tick
(:func:`swarm.formation.slots.turned_kernel`), and the sum as a deviation from it (its
value and derivatives at a chunk's first tick, held at constant acceleration over the
chunk), as they fly a detour (:mod:`swarm.formation.references`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from swarm.formation.detour import smoothstep
from swarm.formation.trajectory import T_HEADING, evaluate
from swarm.scenario import FormationFrame, Scenario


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
    """One event's move of every drone's target, from ``old (N, 3)`` [m] in frame
    ``old_frame`` to ``new (N, 3)`` in ``new_frame``, blended in over ``duration_s`` from
    ``t0_s``."""

    t0_s: float  # [s]
    duration_s: float  # [s]
    old: np.ndarray  # (N, 3) [m]
    old_frame: FormationFrame
    new: np.ndarray  # (N, 3) [m]
    new_frame: FormationFrame


def world_motion(v: np.ndarray, frame: FormationFrame, h: float, w: float,
                 al: float) -> np.ndarray:
    """``[W, W', W''] (N, 9)``: the world offset of body offsets ``v (N, 3)`` in
    ``frame``, and its time derivatives, where the plan's heading is ``h`` [rad], turning
    at ``w`` [rad/s] and ``al`` [rad/s^2] (the module docstring's ``W``; the terms of
    :func:`swarm.formation.slots.turned_kernel`, in the same order)."""
    out = np.zeros((v.shape[0], 9))
    if frame == "world":
        out[:, 0:3] = v
        return out
    ch, sh = math.cos(h), math.sin(h)
    ox = ch * v[:, 0] - sh * v[:, 1]
    oy = sh * v[:, 0] + ch * v[:, 1]
    out[:, 0], out[:, 1], out[:, 2] = ox, oy, v[:, 2]
    out[:, 3], out[:, 4] = -w * oy, w * ox
    out[:, 6] = -al * oy - w * w * ox
    out[:, 7] = al * ox - w * w * oy
    return out


def world_offsets_at(v: np.ndarray, frame: FormationFrame, h: np.ndarray) -> np.ndarray:
    """``W`` at headings ``h (T,)`` [rad]: ``(T, N, 3)`` [m]."""
    if frame == "world":
        return np.broadcast_to(v, (h.size, *v.shape)).copy()
    ch, sh = np.cos(h)[:, None], np.sin(h)[:, None]
    out = np.empty((h.size, *v.shape))
    out[..., 0] = ch * v[:, 0] - sh * v[:, 1]
    out[..., 1] = sh * v[:, 0] + ch * v[:, 1]
    out[..., 2] = v[:, 2]
    return out


def remaining(blends: list[Blend], t: float, heading: np.ndarray) -> np.ndarray:
    """``sum_k (1 - s(u_k)) D_k`` and its time derivatives at time ``t`` [s], where the
    plan's heading, rate and its rate are ``heading (3,)``: ``(N, 9)`` (what the blends
    under way have still to move each drone, in the world)."""
    out = np.zeros((blends[0].old.shape[0], 9)) if blends else np.zeros((0, 9))
    for b in blends:
        d = (world_motion(b.new, b.new_frame, *heading)
             - world_motion(b.old, b.old_frame, *heading))
        s, ds, dds = (float(x[0]) for x in smoothstep(np.array([(t - b.t0_s) / b.duration_s])))
        rate, rate2 = ds / b.duration_s, dds / (b.duration_s * b.duration_s)
        out[:, 0:3] += (1.0 - s) * d[:, 0:3]
        out[:, 3:6] += -rate * d[:, 0:3] + (1.0 - s) * d[:, 3:6]
        out[:, 6:9] += -rate2 * d[:, 0:3] - 2.0 * rate * d[:, 3:6] + (1.0 - s) * d[:, 6:9]
    return out


def event_step(scenario: Scenario, t_s: float) -> int:
    """The exchange tick at which something the scenario schedules at ``t_s`` happens:
    the first at or after it."""
    every = scenario.comm_every
    return -(-round(t_s / scenario.dt_s - 1e-9) // every) * every


def heading_at(scenario: Scenario, t: np.ndarray) -> np.ndarray:
    """The plan's heading, its rate and their rate at times ``t (T,)``: ``(T, 3)``."""
    return evaluate(scenario.trajectory, np.asarray(t, dtype=np.float64))[
        :, T_HEADING:T_HEADING + 3]


@dataclass
class Slots:
    """Who flies which slot, and where each target is headed (mutable: events move
    them). ``lost`` and ``leader`` are the caller's (the references' graph)."""

    scenario: Scenario
    shape: np.ndarray = field(init=False)  # (N, 3) the current shape's listed slots [m]
    slot_of: np.ndarray = field(init=False)  # (N,) the slot each drone flies
    target: np.ndarray = field(init=False)  # (N, 3) each drone's target offset [m]
    frame: FormationFrame = field(init=False)  # the frame the target is in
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
        self.frame = s.formation.frame
        self.change_steps = [event_step(s, c.t_s) for c in s.formation.changes]

    def amend(self, scenario: Scenario) -> None:
        """Fly ``scenario``'s changes from now on: the same scenario with changes added
        after the ones begun (:func:`swarm.actions.amend`)."""
        self.scenario = scenario
        self.change_steps = [event_step(scenario, c.t_s) for c in scenario.formation.changes]

    def _offsets(self) -> np.ndarray:
        """Each drone's offset from the plan's point in the current shape and
        assignment ``(N, 3)``."""
        return self.shape[self.slot_of] - self.shape[self.scenario.leader_index]

    def due_changes(self, step: int) -> list[int]:
        """The changes that begin at or before exchange tick ``step`` and have not yet."""
        return [c for c in range(self.changes_done, len(self.change_steps))
                if self.change_steps[c] <= step]

    def change(self, c: int, step: int, alive: list[int], leader: int) -> None:
        """Begin change ``c`` at tick ``step``: its shape (in its frame), its assignment,
        its blend."""
        ch = self.scenario.formation.changes[c]
        self.shape = np.array(ch.offsets_m, dtype=np.float64)
        self.slot_of = np.arange(len(self.scenario.drones))
        self.changes_done = c + 1
        self._move(step * self.scenario.dt_s, ch.duration_s, alive, leader,
                   ch.frame or self.frame)

    def regroup(self, step: int, alive: list[int], leader: int) -> None:
        """After a loss at tick ``step``: under ``assign = "nearest"`` the drones left
        take the slots anew (``formation.regroup_s``); under ``keep`` nothing moves."""
        f = self.scenario.formation
        if f.assign == "nearest":
            self._move(step * self.scenario.dt_s, f.regroup_s, alive, leader, self.frame)

    def _move(self, t0: float, duration: float, alive: list[int], leader: int,
              frame: FormationFrame) -> None:
        """Assign the slots of the current shape, in ``frame`` (by ``formation.assign``;
        ``leader`` the drone that leads now), and blend every drone's target to its new
        one from ``t0`` [s] over ``duration`` [s]. Distances are the world's at ``t0``."""
        if self.scenario.formation.assign == "nearest":
            h = heading_at(self.scenario, np.array([t0]))[0]
            self.slot_of = self.slot_of.copy()
            followers = [i for i in alive if i != leader]
            mine = self.scenario.leader_index  # the lead slot
            free = [k for k in range(self.shape.shape[0]) if k != mine][:len(followers)]
            now = world_motion(self.target[followers], self.frame, *h)[:, 0:3]
            there = world_motion(self.shape[free] - self.shape[mine], frame, *h)[:, 0:3]
            took = nearest(now, there)
            self.slot_of[leader] = mine
            for f, k in zip(followers, took, strict=True):
                self.slot_of[f] = free[k]
        self.assigned.append((t0, {i: int(self.slot_of[i]) for i in alive}))
        old, old_frame = self.target, self.frame
        self.target, self.frame = self._offsets(), frame
        if frame != old_frame or np.any(self.target != old):
            self.blends.append(Blend(t0, duration, old, old_frame, self.target, frame))

    def at(self, step: int, heading: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """At tick ``step``, the plan's heading, rate and its rate ``heading (3,)`` then:
        the target offsets ``(N, 3)`` (in :attr:`frame`, what the references turn
        exactly) and the deviation ``-sum_k (1 - s) D_k (N, 9)`` from them, in the world
        (:func:`remaining`; zeros without a blend). A blend that has ended is dropped."""
        t = step * self.scenario.dt_s
        self.blends = [b for b in self.blends if t < b.t0_s + b.duration_s]
        if not self.blends:
            return self.target, np.zeros((len(self.scenario.drones), 9))
        return self.target, -remaining(self.blends, t, heading)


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
    """Each drone's offset from the plan's point in the world at times ``t (T,)`` ``(T,
    N, 3)`` [m], through the scenario's changes and the ``losses`` ``(tick, drone
    index)`` (default: its ``[[loss]]``), as the engines fly them (the module
    docstring's ``o(t)``)."""
    t = np.asarray(t, dtype=np.float64)
    n = len(scenario.drones)
    slots = Slots(scenario)
    losses = scheduled_losses(scenario) if losses is None else sorted(losses,
                                                                     key=lambda e: e[0])
    events = sorted([(st, 0, c) for c, st in enumerate(slots.change_steps)]
                    + [(st, 1, i) for st, i in losses], key=lambda e: (e[0], e[1]))
    h = heading_at(scenario, t)[:, 0]
    lost: set[int] = set()
    leader: int | None = scenario.leader_index
    history: list[Blend] = []
    out = np.empty((t.size, n, 3))
    edges = [st * scenario.dt_s for st, _, _ in events]
    start = 0
    for k in range(len(events) + 1):
        stop = t.size if k == len(events) else int(np.searchsorted(t, edges[k] - 1e-12))
        if stop > start:
            span, hs = t[start:stop], h[start:stop]
            o = world_offsets_at(slots.target, slots.frame, hs)
            for b in history:
                s, _, _ = smoothstep((span - b.t0_s) / b.duration_s)
                d = world_offsets_at(b.new, b.new_frame, hs) - world_offsets_at(
                    b.old, b.old_frame, hs)
                o -= (1.0 - s)[:, None, None] * d
            out[start:stop] = o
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
