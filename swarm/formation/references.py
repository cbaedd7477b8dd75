"""Formation references: what each drone is told to fly, from the plan and from the
states its neighbours exchange (the consensus law of :mod:`swarm.formation.consensus`).

Every ``comm_every`` ticks :class:`References` turns the exchanged states into, per
drone, a *mode* and a *base* row; over the ticks that follow, :func:`reference_kernel`
(inside the engine's JIT loop) turns the trajectory rows, the mode and the base into the
reference row ``[p (3), v (3), a (3), psi]`` the flight controller tracks. The
in-process engine uses :meth:`References.rows` for all drones at once, a drone process
:meth:`References.row` for itself; both compute the same numbers.

The leader's detours off the plan (``[[leader.detour]]``, :mod:`swarm.formation.detour`) ride on
the consensus mode: the leader's row is its slot plus a "deviation" that is the detour's
offset, velocity and acceleration at the chunk's first tick, which
:func:`reference_kernel` extrapolates at constant acceleration over the chunk, as it
does a follower's deviation. The chunk is then ``comm_every`` ticks, what a drone process
flies between two updates, so both engines fly the same numbers; holding the detour's
acceleration that long errs by at most its jerk times the chunk
(:func:`swarm.formation.detour.jerk_max`). The followers are never told the detours: their rows
read only the states they hear (:func:`as_told` drops them from a follower's copy).

A steered drone (:mod:`swarm.formation.steering`) leaves its row for a point of its own
(:data:`REF_FREE`: position, velocity and acceleration, at constant acceleration over the
chunk), from where its row's reference was at its first setpoint. With
``formation.plan = "leader"`` a follower's row is such a point too, from its talkers'
positions less their offsets, their velocities and accelerations: it reads no plan. In
the path frame its offset turns with the frame's heading (:data:`REF_FREE_TURNING`),
which travels on the wire: the leader sends its plan's heading and rate, a follower the
weighted mean of its talkers', held at that rate over the chunk
(:meth:`References.frame_heading`). A steered leader turns the formation as its plan's
heading does: setpoints say nothing of headings.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numba
import numpy as np

from swarm.control.layout import N_REF
from swarm.formation import consensus, detour, safety, trajectory
from swarm.formation.consensus import COUPLINGS, Coupling
from swarm.formation.shapes import Slots, scheduled_losses, successor
from swarm.formation.slots import slot_kernel, slots_kernel, turned_kernel, unturned
from swarm.formation.steering import Steering
from swarm.formation.trajectory import T_HEADING
from swarm.scenario import Formation, Leader, Scenario

# How a drone's reference derives from the trajectory rows over a chunk (``mode``), and
# what ``base (N_BASE,)`` holds for it:
REF_TRAJECTORY = 0  # its slot on the plan: base[0:3] its offset from the leader's
REF_CONSENSUS = 1  # pva: its slot + the talkers' mean deviation D, D', D'' (base[3:12])
REF_HOLD = 2  # a fixed position base[0:3]
REF_CONSENSUS_PV = 3  # pv: position base[0:3] moving with velocity base[3:6], and an
# acceleration feed-forward base[6:9] (zero: bench/disturbance_sharing.py sets one)
REF_FREE = 4  # a point of its own, not on the plan (steering): base[0:3] its position,
# base[3:6] its velocity, base[6:9] its acceleration, held over the chunk, base[9] its yaw
REF_FREE_TURNING = 5  # its offset base[12:15] from a point (base[0:9] as REF_FREE's), in a
# frame at heading base[10] turning at base[11] (held over the chunk); base[9] its yaw
B_DEVIATION = 3  # REF_CONSENSUS: base[3:12] the deviation D, D', D'' (a detour's d, d', d'')
B_SAFETY = 15  # every mode: base[15:18] an acceleration the safety filter adds [m/s^2]
N_BASE = 18
_FIRST = np.zeros(1, dtype=np.int64)  # (pva_follow's "which" for a formation of one)


@numba.njit(cache=True, error_model="numpy")
def reference_kernel(traj, mode, base, j, dt, r, slot):
    """Reference row ``r (N_REF,)`` at tick ``j`` of the chunk (see the modes above);
    ``slot (9,)`` is scratch."""
    for k in range(N_REF):
        r[k] = traj[j, k]
    tau = j * dt
    if mode == REF_TRAJECTORY or mode == REF_CONSENSUS:
        h = T_HEADING
        if traj[j, h] == 0.0 and traj[j, h + 1] == 0.0 and traj[j, h + 2] == 0.0:
            for k in range(3):  # offsets that do not turn: the same numbers, no trigonometry
                r[k] += base[k]
        else:
            slot_kernel(traj[j], base, slot)
            for k in range(9):
                r[k] = slot[k]
        if mode == REF_CONSENSUS:  # the deviation, at constant acceleration
            for k in range(3):
                r[k] += base[3 + k] + base[6 + k] * tau + 0.5 * base[9 + k] * tau * tau
                r[3 + k] += base[6 + k] + base[9 + k] * tau
                r[6 + k] += base[9 + k]
    elif mode == REF_CONSENSUS_PV:
        for k in range(3):
            r[k] = base[k] + base[3 + k] * tau
            r[3 + k] = base[3 + k]
            r[6 + k] = base[6 + k]
    elif mode == REF_FREE:
        for k in range(3):
            r[k] = base[k] + base[3 + k] * tau + 0.5 * base[6 + k] * tau * tau
            r[3 + k] = base[3 + k] + base[6 + k] * tau
            r[6 + k] = base[6 + k]
        r[9] = base[9]
    elif mode == REF_FREE_TURNING:
        for k in range(3):
            slot[k] = base[k] + base[3 + k] * tau + 0.5 * base[6 + k] * tau * tau
            slot[3 + k] = base[3 + k] + base[6 + k] * tau
            slot[6 + k] = base[6 + k]
        turned_kernel(slot, base[10] + base[11] * tau, base[11], 0.0, base[12:15], r)
        r[9] = base[9]
    else:  # hold a position
        for k in range(3):
            r[k] = base[k]
            r[3 + k] = 0.0
            r[6 + k] = 0.0
    for k in range(3):  # (zero unless the safety filter changed the command)
        if base[B_SAFETY + k] != 0.0:
            r[6 + k] += base[B_SAFETY + k]


@numba.njit(cache=True)
def pva_follow(held: np.ndarray, means: np.ndarray, has: np.ndarray, rel: np.ndarray,
               start: np.ndarray, which: np.ndarray, mode: np.ndarray,
               base: np.ndarray) -> None:
    """The ``pva`` law for the followers ``which (K,)`` of ``B`` copies of ``N`` drones:
    each one's mode and base from its talkers' mean deviation ``means (B, N, 9)`` where
    it ``has (N,)`` one, else from what it last heard, ``held (B, N, 9)`` (updated in
    place; NaN: it never heard anyone, so it holds its ``start (N, 3)``). ``rel (N, 3)``:
    the offsets from the leader's. Writes rows ``which`` of ``mode (B, N)`` and ``base
    (B, N, N_BASE)``."""
    for bi in range(held.shape[0]):
        for i in which:
            h = held[bi, i]
            if has[i]:
                h[:] = means[bi, i]
            elif not np.isnan(h[0]):
                h[3:9] = 0.0  # keep the last deviation, without extrapolating it
            row = base[bi, i]
            row[:] = 0.0
            if np.isnan(h[0]):  # never heard anyone: stay where it started
                row[0:3] = start[i]
                mode[bi, i] = REF_HOLD
            else:
                row[0:3] = rel[i]
                row[3:12] = h
                mode[bi, i] = REF_CONSENSUS


@numba.njit(cache=True)
def pva_rows_kernel(kin: np.ndarray, row: np.ndarray, rel: np.ndarray, start: np.ndarray,
                    lists_start: np.ndarray, talker: np.ndarray, weight: np.ndarray,
                    followers: np.ndarray, held: np.ndarray, mode: np.ndarray,
                    base: np.ndarray) -> None:
    """:meth:`References.rows` under the ``pva`` law, nothing held, for ``B`` copies of
    one formation: from their exchanged states ``kin (B, N, 9)`` at trajectory row ``row
    (N_TRAJ,)``, with the talkers as :func:`consensus.talker_lists` gives them and the
    ``followers (K,)``, writes ``mode (B, N)`` and ``base (B, N, N_BASE)`` (everyone but
    the followers on its slot of the plan) and updates ``held (B, N, 9)``. One compiled
    home for the law, so that every engine computes the same numbers (no followers: the
    decentralised rows)."""
    n = rel.shape[0]
    slots = np.empty((n, 9))
    slots_kernel(row, rel, slots)
    dev = np.empty(kin.shape)
    for b in range(kin.shape[0]):
        for i in range(n):
            for k in range(9):
                dev[b, i, k] = kin[b, i, k] - slots[i, k]
            mode[b, i] = REF_TRAJECTORY
            base[b, i, :] = 0.0
            base[b, i, 0:3] = rel[i]
    if followers.size == 0:
        return
    means = np.empty(kin.shape)
    consensus.means_kernel(lists_start, talker, weight, dev, means)
    has = lists_start[1:] > lists_start[:-1]
    pva_follow(held, means, has, rel, start, followers, mode, base)


def barrier_of(scenario: Scenario) -> safety.Barrier:
    """The safety filter's barrier the scenario's formation names; the most it commands
    on an axis is the outer loop's horizontal limit ``g tan(tilt_max)`` [m/s^2]."""
    f = scenario.formation
    tilt = np.radians(scenario.controller.position.tilt_max_deg)
    return safety.Barrier(f.min_separation_m, f.safety_radius_m, f.safety_rate_per_s,
                          float(scenario.vehicle.gravity_mps2 * np.tan(tilt)))


def guard_rows(barrier: safety.Barrier, kp: float, kd: float, dt: float,
               rows: Sequence[tuple[int, int]], traj: np.ndarray, mode: np.ndarray,
               base: np.ndarray, exchanged: np.ndarray, heard: np.ndarray,
               log: GuardLog, t_s: float = 0.0) -> None:
    """The safety filter (:mod:`swarm.formation.safety`) on the reference rows of the
    ``(row, drone index)`` pairs ``rows`` of ``mode``/``base`` over the chunk ``traj``:
    each drone's command at the chunk's first tick (the outer loop's law ``kp (r - p) +
    kd (r' - v) + r''`` on its row, on all three axes) filtered against every other drone
    it hears (``heard (N,)``) within the radius, from the states ``exchanged (N, 9)``;
    a change rides on the row as an acceleration (:data:`B_SAFETY`) over the chunk, and
    goes in ``log`` (the chunk starting at ``t_s`` [s])."""
    ref, scratch = np.empty(N_REF), np.empty(9)
    span = traj.shape[0] * dt
    r2 = barrier.radius_m * barrier.radius_m
    for r, i in rows:
        if not heard[i]:
            continue
        near = heard.copy()
        near[i] = False
        d = exchanged[:, 0:3] - exchanged[i, 0:3]  # (squared as the engine's check is)
        near &= d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2] < r2
        if not near.any():
            continue  # (the common case: nobody within the radius)
        reference_kernel(traj, mode[r], base[r], 0, dt, ref, scratch)
        own = exchanged[i]
        a_nom = ref[6:9] + kp * (ref[0:3] - own[0:3]) + kd * (ref[3:6] - own[3:6])
        got = safety.safe_acceleration(barrier, own, exchanged[near], a_nom)
        log.add(i, got, a_nom, span, t_s)
        if got.status != safety.UNCHANGED:
            base[r, B_SAFETY:B_SAFETY + 3] = got.acceleration - a_nom


def as_told(scenario: Scenario, index: int) -> Scenario:
    """The scenario as drone ``index`` is told it: the ``[leader]`` table (the detours)
    is the leader's alone, so a follower's copy has none. A follower that becomes the
    leader's successor therefore flies no detour: it was never told of one (and the
    in-process engine, which knows them all, flies none after the leader is lost)."""
    if index == scenario.leader_index or not scenario.leader.detours:
        return scenario
    return replace(scenario, leader=Leader())


def _wrap(angle):
    """``angle`` [rad] wrapped into ``[-pi, pi)``."""
    return np.remainder(angle + np.pi, 2.0 * np.pi) - np.pi


DECENTRALISED_NEEDS_A_PLAN = (
    "formation.plan: 'leader' tells the followers no plan, so decentralised drones have "
    "none to fly; fly it with consensus coupling")


@dataclass
class References:
    """Reference rows for one scenario's drones: the leader on its slot of the plan (and
    off it on the scenario's detours), the followers from consensus (``formation.law``),
    or, decentralised, each on its slot (the leader still on its detours).

    Mutable on purpose: drones can be lost during a distributed run.
    """

    scenario: Scenario
    coupling: Coupling = "consensus"
    graph: consensus.Graph = field(init=False)
    hold: np.ndarray | None = None  # (N, 3) everyone holds these positions (policy "hold")
    lost: set[int] = field(default_factory=set)  # indices of drones lost
    steering: Steering | None = None  # a pilot's setpoints (:mod:`swarm.formation.steering`)
    # Per follower, what it last heard: pva the talkers' mean deviation from their slots
    # (D, D', D''), NaN until it first hears someone; pv its reference (position,
    # velocity), its start until then.
    _held: np.ndarray = field(init=False)  # (N, 9)

    def __post_init__(self) -> None:
        if self.coupling not in COUPLINGS:
            raise ValueError(f"coupling: expected one of {COUPLINGS}, got {self.coupling!r}")
        self.plan = self.scenario.formation.plan
        if self.plan == "leader" and self.coupling == "decentralised":
            raise ValueError(DECENTRALISED_NEEDS_A_PLAN)
        self.graph = consensus.build_graph(self.scenario)
        self.law = self.scenario.formation.law
        n = len(self.scenario.drones)
        self._start = np.array([d.initial_position_m for d in self.scenario.drones],
                               dtype=float)
        self._held = np.full((n, 9), np.nan)
        # plan "leader" in the path frame: per follower, the frame's heading it last heard
        # [rad], its rate [rad/s] and the tick it heard them at
        self.turns = self.plan == "leader" and self.scenario.formation.frame == "path"
        self._turn = np.zeros((n, 3))
        if self.law == "pv":  # until a follower first hears someone, it holds its start
            self._held[:, 0:3], self._held[:, 3:6] = self._start, 0.0
        # Offsets from the first leader's: a successor keeps the formation where it was.
        # They move at shape changes and re-assignments (swarm.formation.shapes): _rel is
        # the slots' targets at the last update (in the frame the shape is in then),
        # _blend each drone's deviation from its target's slot then (world frame, [B,
        # B', B''], zeros but while a blend is under way).
        self.shapes = Slots(self.scenario)
        # The rows keep the heading if the offsets turn with it at any time (the path
        # frame, or a change into it); :meth:`_framed` drops it while they do not.
        f = self.scenario.formation
        self._turning_rows = "path" in {f.frame, *(c.frame for c in f.changes)}
        self._rel = self.shapes.target
        self._blend = np.zeros((n, 9))
        self._blending = False
        self._gone: list[tuple[int, int | None]] = []  # (lost index, its successor), in order
        self._losses = scheduled_losses(self.scenario)
        self._edges = self.scenario.formation  # whose edges the graph has (a change's)
        self.nearest = self.scenario.formation.assign == "nearest"
        cbf = self.scenario.formation.safety == "cbf"
        self.barrier = barrier_of(self.scenario) if cbf else None
        self.guarded = GuardLog(n)
        self.losses: list[Lost] = []  # the drones lost, in order
        self._step = 0  # the tick of the last update
        self._shaped: int | None = None  # the tick _reshape last took (None: take it anew)
        self._detours = self.scenario.leader.detours
        ids = self.scenario.drone_ids
        self._steerable = [ids.index(i) for i in self.scenario.steerable_ids]

    @property
    def chunk(self) -> int:
        """Ticks between reference updates: ``comm_every`` where followers listen or the
        leader flies a detour (its row is updated as often as a drone process updates it:
        see the module docstring), else up to 1000 (every row is a plan's slot)."""
        followers = len(self.scenario.drones) > 1 and self.coupling == "consensus"
        s = self.scenario
        if (followers or self._detours or self.steering is not None or s.formation.changes
                or s.losses or self.barrier is not None):
            return self.scenario.comm_every
        return min(self.scenario.steps, 1000)

    @property
    def detour_flier(self) -> int | None:
        """The drone (index) that flies the scenario's detours now: the scenario's leader,
        until it is lost or everyone holds; None then, or without detours."""
        lead = self.scenario.leader_index
        if not self._detours or lead in self.lost or self.hold is not None:
            return None
        return lead

    def detour_at(self, steps: np.ndarray) -> np.ndarray:
        """The detours' ``[d, d', d'']`` rows ``(K, 9)`` at ticks ``steps (K,)``: the
        deviation the detour flier's row holds over a chunk from each tick."""
        return detour.evaluate(self._detours,
                               np.asarray(steps, dtype=np.float64) * self.scenario.dt_s)

    def _fly_detour(self, index: int, step0: int, mode: np.ndarray, base: np.ndarray) -> None:
        """Drone ``index``'s row, ``mode (1,)`` and ``base (N_BASE,)``, on the detour from
        tick ``step0`` if it is the :attr:`detour_flier` (else left as it is)."""
        if index != self.detour_flier:
            return
        mode[0] = REF_CONSENSUS
        base[B_DEVIATION:B_DEVIATION + detour.N_DETOUR] = self.detour_at(np.array([step0]))[0]

    def rows(self, step0: int, n: int, exchanged: np.ndarray, heard: np.ndarray | None = None,
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """How each drone's reference evolves over ticks ``step0 .. step0 + n - 1``.

        Args:
            exchanged: ``(N, 9)`` the drones' states exchanged at ``step0``
                (:meth:`DroneSet.exchanged`; rows of drones not heard may be NaN, they
                are not read).
            heard: ``(N,)`` bool, whose states are fresh enough to use (default all).

        Returns:
            ``(traj (n, N_TRAJ), mode (N,), base (N, N_BASE))`` as :meth:`DroneSet.advance`
            takes.
        """
        self._reshape(step0)
        told = exchanged - self._blend if self._blending else exchanged
        traj, mode, base = self._plan_rows(step0, n, told, heard)
        everyone = [(i, i) for i in range(len(self.scenario.drones))]
        self._add_blend(everyone, mode, base)
        self._steer([(i, i) for i in self._steerable], step0, traj, mode, base)
        self._guard(everyone, traj, mode, base, exchanged, heard)
        return traj, mode, base

    def amend(self, scenario: Scenario) -> None:
        """Fly ``scenario`` from now on: this one with losses and shape changes added
        that are yet to come (a live run's actions, :func:`swarm.actions.amend`); the
        references so far are what they would have been."""
        self.scenario = scenario
        self.shapes.amend(scenario)
        self._losses = scheduled_losses(scenario)
        self._shaped = None

    def begin(self, step0: int) -> None:
        """Take the shape changes due at tick ``step0`` (a drone process does, before it
        gathers that tick's states: a new graph's talkers are the ones it waits for);
        :meth:`rows` and :meth:`row` do it anyway."""
        self._reshape(step0)

    def _reshape(self, step0: int) -> None:
        """The formation's shape at tick ``step0``: the changes that begin now (their
        graph at once), and where the blends under way stand
        (:class:`swarm.formation.shapes.Slots`)."""
        if self.hold is not None or self._shaped == step0:
            return  # (a drone process's begin and row take the same tick: once)
        for c in self.shapes.due_changes(step0):
            self.shapes.change(c, step0, self._alive(), self.graph.leader)
            change = self.scenario.formation.changes[c]
            self._edges = change.formation(self._edges)
            if self.nearest:
                self.graph = self._slot_graph(self.graph.leader)
            elif change.edges is not None:
                self.graph = self._graph_of(self._edges)
        if self.shapes.blends:
            heading = self.trajectory_rows(step0, 1)[0, T_HEADING:T_HEADING + 3]
            self._rel, self._blend = self.shapes.at(step0, heading)
            self._blending = bool(self._blend.any())
        else:  # (what shapes.at says then, without the work: a drone's every tick)
            self._rel = self.shapes.target
            if self._blending:
                self._blend, self._blending = np.zeros_like(self._blend), False
        self._shaped = step0

    def _framed(self, traj: np.ndarray) -> np.ndarray:
        """The trajectory rows ``traj`` as the slots' frame now reads them: without the
        heading while the offsets are in the world frame (a scenario that changes frame
        keeps it in its rows, :meth:`_evaluate`)."""
        if not self._turning_rows or self.shapes.frame == "path":
            return traj
        out = traj.copy()
        out[:, T_HEADING:T_HEADING + 3] = 0.0
        return out

    def _alive(self) -> list[int]:
        return [i for i in range(len(self.scenario.drones)) if i not in self.lost]

    def _graph_of(self, f: Formation) -> consensus.Graph:
        """The graph of ``f``'s edges (a shape change's), less the drones lost so far (a
        leader lost handed over to its successor, as it was)."""
        g = consensus.build_graph(replace(self.scenario, formation=f))
        for index, succ in self._gone:
            g = g.without(index, successor=succ)
        return g

    def _slot_graph(self, leader: int) -> consensus.Graph:
        """``assign = "nearest"``: the current edges read between the slots the drones
        left fly (:func:`swarm.formation.consensus.slot_graph`)."""
        slot_of = {i: int(self.shapes.slot_of[i]) for i in self._alive()}
        return consensus.slot_graph(self.scenario, self._edges, slot_of, leader)

    def _add_blend(self, rows: Sequence[tuple[int, int]], mode: np.ndarray,
                   base: np.ndarray) -> None:
        """Add each drone's blend deviation (:meth:`_reshape`) to its row, for the
        ``(row, drone index)`` pairs ``rows``: on the plan's slot it becomes a
        deviation (:data:`REF_CONSENSUS`), else it moves the row's point; a drone told to
        hold does not blend."""
        if not self._blending:
            return
        for r, i in rows:
            b = self._blend[i]
            if mode[r] == REF_TRAJECTORY:
                mode[r] = REF_CONSENSUS
                base[r, B_DEVIATION:B_DEVIATION + 9] = b
            elif mode[r] == REF_CONSENSUS:
                base[r, B_DEVIATION:B_DEVIATION + 9] += b
            elif mode[r] in (REF_CONSENSUS_PV, REF_FREE):
                base[r, 0:9] += b

    def _guard(self, rows: Sequence[tuple[int, int]], traj: np.ndarray, mode: np.ndarray,
               base: np.ndarray, exchanged: np.ndarray, heard: np.ndarray | None) -> None:
        """:func:`guard_rows` for the ``(row, drone index)`` pairs ``rows``, the drones
        lost heard by nobody."""
        if self.barrier is None or self.hold is not None:
            return
        heard_ok = np.isfinite(exchanged[:, 0])
        if heard is not None:
            heard_ok &= heard
        for i in self.lost:
            heard_ok[i] = False
        pos = self.scenario.controller.position
        guard_rows(self.barrier, pos.kp, pos.kd, self.scenario.dt_s, rows, traj, mode, base,
                   exchanged, heard_ok, self.guarded, self._step * self.scenario.dt_s)

    def frame_heading(self, index: int, step: int) -> np.ndarray:
        """The heading [rad] and rate [rad/s] of the formation's frame as drone ``index``
        flies it at tick ``step`` ``(2,)``, what its state message carries: zero unless a
        follower is told no plan in the path frame; the leader's plan's heading; a
        follower's as it last heard it, at its rate since."""
        if not self.turns:
            return np.zeros(2)
        if index == self.graph.leader:
            return self.trajectory_rows(step, 1)[0, T_HEADING:T_HEADING + 2].copy()
        h, w, since = self._turn[index]
        return np.array([h + w * ((step - since) * self.scenario.dt_s), w])

    def frame_headings(self, step: int) -> np.ndarray:
        """:meth:`frame_heading` of every drone ``(N, 2)``."""
        return np.array([self.frame_heading(i, step) for i in range(len(self.scenario.drones))])

    def _plan_rows(self, step0: int, n: int, exchanged: np.ndarray,
                   heard: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`rows` on the plan and the detours, before any steering."""
        traj = self._framed(self.trajectory_rows(step0, n))
        self._step = step0
        nd = len(self.scenario.drones)
        base = np.zeros((nd, N_BASE))
        if self.hold is not None:
            base[:, 0:3] = self.hold
            return traj, np.full(nd, REF_HOLD), base
        mode = np.empty(nd, dtype=np.int64)
        if self.turns:
            base[:, 0:3] = self._rel
            mode[:] = REF_TRAJECTORY  # (the leader's row; the followers' follow)
            headings = self.frame_headings(step0)
            key = None if heard is None else tuple(heard.tolist())
            for i in self.graph.follower_index:
                js, wi = consensus.talker_weights(self.graph, i, key)
                self._follow_turning(i, step0, js, wi, exchanged, headings, mode[i:i + 1],
                                     base[i])
        elif self.plan == "leader":
            base[:, 0:3] = self._rel
            mode[:] = REF_TRAJECTORY  # (the leader's row; the followers' follow)
            means, has = consensus.talker_means(self.graph, self._off_slots(exchanged)[None],
                                                heard)
            for i in self.graph.follower_index:
                self._follow_free(i, means[0, i], bool(has[i]), mode[i:i + 1], base[i])
        elif self.coupling == "decentralised" or self.law == "pva":
            key = None if heard is None else tuple(heard.tolist())
            pva_rows_kernel(np.ascontiguousarray(exchanged, dtype=np.float64)[None],
                            traj[0], self._rel, self._start,
                            *consensus.talker_lists(self.graph, key), self.plan_followers,
                            self._held[None], mode[None], base[None])
        else:
            base[:, 0:3] = self._rel
            mode[:] = REF_TRAJECTORY
            slots = self._slots(traj[0], range(nd))
            means, has = consensus.talker_means(self.graph, (exchanged - slots)[None], heard)
            for i in self.graph.follower_index:
                self._follow_pv(i, slots[i], means[0, i], bool(has[i]), mode[i:i + 1],
                                base[i])
        lead = self.scenario.leader_index
        self._fly_detour(lead, step0, mode[lead:lead + 1], base[lead])
        return traj, mode, base

    @property
    def plan_followers(self) -> np.ndarray:
        """The drones whose rows the consensus law writes (none when decentralised)."""
        if self.coupling == "decentralised":
            return np.empty(0, dtype=np.int64)
        return self.graph.follower_index

    def row(self, index: int, step0: int, n: int, exchanged: np.ndarray,
            heard: np.ndarray | None = None, headings: np.ndarray | None = None,
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`rows` for drone ``index`` alone, as a drone process needs it:
        ``(traj (n, N_TRAJ), mode (1,), base (1, N_BASE))``, row ``index`` of
        :meth:`rows` to the bit (it reads only whom the drone hears, in the same sum:
        :func:`consensus.weighted_sum`). ``headings (N, 2)``: the frame headings its
        talkers' messages carry (:meth:`frame_heading`; read where :attr:`turns`). Only
        drone ``index``'s held reference is updated."""
        self._reshape(step0)
        told = exchanged - self._blend if self._blending else exchanged
        traj, mode, base = self._plan_row(index, step0, n, told, heard, headings)
        self._add_blend([(0, index)], mode, base)
        if index in self._steerable:
            self._steer([(0, index)], step0, traj, mode, base)
        self._guard([(0, index)], traj, mode, base, exchanged, heard)
        return traj, mode, base

    def _steer(self, rows: Sequence[tuple[int, int]], step0: int, traj: np.ndarray,
               mode: np.ndarray, base: np.ndarray) -> None:
        """Replace the row of each steered drone of ``rows`` (``(row, drone index)``
        pairs) by its steered point's (:meth:`Steering.base`), which starts where the
        row's reference is at ``step0``. Nobody is steered in a formation told to hold,
        nor once lost."""
        if self.steering is None or self.hold is not None:
            return
        ref, scratch = np.empty(N_REF), np.empty(9)
        for r, i in rows:
            if i in self.lost or not self.steering.steered(i, step0):
                continue  # (the common case, each tick of a leader's process: no setpoint)
            reference_kernel(traj, mode[r], base[r], 0, self.scenario.dt_s, ref, scratch)
            got = self.steering.base(i, step0, ref)
            if got is not None:
                mode[r] = REF_FREE
                base[r, :] = 0.0
                base[r, 0:9] = got
                base[r, 9] = ref[9]  # (the yaw its row had: setpoints say nothing of it)

    def _plan_row(self, index: int, step0: int, n: int, exchanged: np.ndarray,
                  heard: np.ndarray | None, headings: np.ndarray | None = None,
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`row` on the plan and the detours, before any steering."""
        traj = self._framed(self.trajectory_rows(step0, n))
        self._step = step0
        base = np.zeros((1, N_BASE))
        if self.hold is not None:
            base[0, 0:3] = self.hold[index]
            return traj, np.array([REF_HOLD]), base
        if self.coupling == "decentralised" or index == self.graph.leader:
            base[0, 0:3] = self._rel[index]
            mode = np.array([REF_TRAJECTORY], dtype=np.int64)
            self._fly_detour(index, step0, mode, base[0])
            return traj, mode, base
        js, wi = consensus.talker_weights(self.graph, index,
                                          None if heard is None else tuple(heard.tolist()))
        if self.turns:
            if headings is None:
                raise ValueError("a follower told no plan in the path frame needs its "
                                 "talkers' headings")
            mode = np.empty(1, dtype=np.int64)
            self._follow_turning(index, step0, js, wi, exchanged, headings, mode, base[0])
            return traj, mode, base
        mean = None
        if js.size:
            mean = np.empty(9)
            told = (self._off_slots(exchanged)[js] if self.plan == "leader"
                    else exchanged[js] - self._slots(traj[0], js))
            consensus.weighted_sum(wi, np.arange(js.size), told, mean)
        mode = np.empty(1, dtype=np.int64)
        if self.plan == "leader":
            self._follow_free(index, mean if mean is not None else np.full(9, np.nan),
                              js.size > 0, mode, base[0])
            return traj, mode, base
        if self.law == "pv":
            slot = self._slots(traj[0], [index])[0]
            self._follow_pv(index, slot, mean, js.size > 0, mode, base[0])
            return traj, mode, base
        # its row alone, as a formation of one (no array as long as the swarm)
        at = slice(index, index + 1)
        pva_follow(self._held[None, at], (np.full(9, np.nan) if mean is None else mean)[None, None],
                   np.array([mean is not None]), self._rel[at], self._start[at], _FIRST,
                   mode[None], base[None])
        return traj, mode, base

    def _off_slots(self, exchanged: np.ndarray) -> np.ndarray:
        """``formation.plan = "leader"``: what each drone's exchanged row says of the
        leader's point, ``(N, 9)``: its position less its offset from the leader, its
        velocity and acceleration (no plan: the slots are the offsets alone)."""
        out = np.array(exchanged, dtype=np.float64)
        out[:, 0:3] -= self._rel
        return out

    def _follow_free(self, i: int, mean: np.ndarray, has: bool, mode: np.ndarray,
                     base: np.ndarray) -> None:
        """``formation.plan = "leader"``: follower ``i``'s mode ``(1,)`` and base
        ``(N_BASE,)`` (written) from its talkers' mean ``(9,)`` of :meth:`_off_slots`, if
        it ``has`` one: its offset from that point, moving with its velocity and
        acceleration (:data:`REF_FREE`), at the yaw it started with; else from what it last
        heard, held and not extrapolated; else (never heard) it holds its start."""
        h = self._held[i]
        if has:
            h[:] = mean
        elif not np.isnan(h[0]):
            h[3:9] = 0.0
        base[:] = 0.0
        if np.isnan(h[0]):
            base[0:3] = self._start[i]
            mode[0] = REF_HOLD
            return
        base[0:3] = h[0:3] + self._rel[i]
        base[3:9] = h[3:9]
        base[9] = self.scenario.drones[i].initial_yaw_rad  # (no plan: it keeps its heading)
        mode[0] = REF_FREE

    def _follow_turning(self, i: int, step0: int, js: np.ndarray, wi: np.ndarray,
                        exchanged: np.ndarray, headings: np.ndarray, mode: np.ndarray,
                        base: np.ndarray) -> None:
        """:meth:`_follow_free` in the path frame: follower ``i``'s mode ``(1,)`` and base
        ``(N_BASE,)`` (written) from its talkers ``js`` with weights ``wi``. Each talker
        says where the leader's point is (its state less its offset turned by the heading
        its message carries, :func:`swarm.formation.slots.unturned`) and the frame's heading (taken
        within half a turn of the first talker's, itself within half a turn of the
        follower's own, so that a mean across +-pi is one) and rate; their weighted mean
        is the point the follower's offset turns about, at that heading and rate
        (:data:`REF_FREE_TURNING`). Heard nobody: it holds the point and turns no
        further."""
        held, turn = self._held[i], self._turn[i]
        own = turn[0] + turn[1] * ((step0 - turn[2]) * self.scenario.dt_s)
        if js.size:
            first = own + _wrap(headings[js[0], 0] - own)
            h = first + _wrap(headings[js, 0] - first)
            told = np.empty((js.size, 11))
            told[:, 0:9] = unturned(exchanged[js, 0:9], h, headings[js, 1], self._rel[js])
            told[:, 9], told[:, 10] = h, headings[js, 1]
            mean = np.empty(11)
            consensus.weighted_sum(wi, np.arange(js.size), told, mean)
            held[:] = mean[0:9]
            turn[:] = mean[9], mean[10], step0
        else:
            if not np.isnan(held[0]):
                held[3:9] = 0.0
            turn[:] = own, 0.0, step0
        base[:] = 0.0
        if np.isnan(held[0]):
            base[0:3] = self._start[i]
            mode[0] = REF_HOLD
            return
        base[0:9] = held
        base[9] = self.scenario.drones[i].initial_yaw_rad  # (no plan: it keeps its heading)
        base[10], base[11] = turn[0], turn[1]
        base[12:15] = self._rel[i]
        mode[0] = REF_FREE_TURNING

    def _slots(self, row: np.ndarray, which: Sequence[int] | np.ndarray) -> np.ndarray:
        """Slot kinematics ``(K, 9)`` of drones ``which`` at trajectory row ``row``."""
        out = np.empty((len(which), 9))
        slots_kernel(row, self._rel[np.asarray(which, dtype=np.int64)], out)
        return out

    def _follow_pv(self, i: int, slot: np.ndarray, mean: np.ndarray | None, has: bool,
                   mode: np.ndarray, base: np.ndarray) -> None:
        """The ``pv`` law for follower ``i``: its mode ``mode (1,)`` and base ``base
        (N_BASE,)`` (written) from its talkers' mean deviation ``(9,)`` (if it ``has``
        one) and its slot's kinematics ``slot (9,)`` now, else what it last heard."""
        base[:] = 0.0
        if has and mean is not None:
            self._held[i, 0:6] = slot[0:6] + mean[0:6]
        base[0:6] = self._held[i, 0:6]
        mode[0] = REF_CONSENSUS_PV

    _BLOCK = 4096  # trajectory rows evaluated at a time

    def trajectory_rows(self, step0: int, n: int) -> np.ndarray:
        """Trajectory rows for ticks ``step0 .. step0 + n - 1``, evaluated a block at a
        time (a pure function of time, so caching changes no number); in the world frame
        without the heading (offsets do not turn)."""
        first, last = step0 // self._BLOCK, (step0 + n - 1) // self._BLOCK
        if first != last or getattr(self, "_block", None) != first:
            if first != last:
                return self._evaluate((step0 + np.arange(n)) * self.scenario.dt_s)
            t = (first * self._BLOCK + np.arange(self._BLOCK)) * self.scenario.dt_s
            self._block, self._rows = first, self._evaluate(t)
        k = step0 - first * self._BLOCK
        return self._rows[k:k + n]

    def _last_references(self) -> np.ndarray:
        """Where each drone's reference stood at the last update ``(N, 3)`` [m]: the
        positions a formation told to hold keeps."""
        n = len(self.scenario.drones)
        row = self._framed(self.trajectory_rows(self._step, 1))[0]
        out = self._slots(row, range(n))[:, 0:3]
        if self.coupling == "consensus":
            for i in self.graph.followers():
                if self.plan == "leader":
                    ok = np.isfinite(self._held[i, 0])
                    pva = np.zeros(9)
                    if ok:  # (the frame's heading: zero in the world frame)
                        pva[0:3] = self._held[i, 0:3]
                        turned_kernel(pva, self.frame_heading(i, self._step)[0], 0.0, 0.0,
                                      self._rel[i], pva)
                    out[i] = pva[0:3] if ok else self._start[i]
                elif self.law == "pv":
                    out[i] = self._held[i, 0:3]
                elif np.isfinite(self._held[i, 0]):
                    out[i] += self._held[i, 0:3]
                else:
                    out[i] = self._start[i]
        return out + self._blend[:, 0:3]

    def _evaluate(self, t: np.ndarray) -> np.ndarray:
        rows = trajectory.evaluate(self.scenario.trajectory, t)
        if not self._turning_rows:
            rows[:, T_HEADING:T_HEADING + 3] = 0.0
        return rows

    def lose(self, index: int, step: int | None = None) -> int | None:
        """Drop drone ``index`` from the graph at tick ``step`` (default: the last
        update's); returns the new leader's index if the leader was lost and the policy
        names a successor, else None. Under ``formation.assign = "nearest"`` the drones
        left take the slots anew from that tick."""
        step = self._step if step is None else step
        self.lost.add(index)
        self._shaped = None  # (the slots may be dealt anew)
        succ: int | None = None
        if index == self.graph.leader:
            succ = successor(self.scenario, self.lost - {index}, index, self.graph.n)
            # (plan "leader": nobody else knows a plan to lead on, so everyone holds)
            if (self.scenario.formation.leader_loss == "hold" or succ is None
                    or self.plan == "leader"):
                self.hold = self._last_references()
                self.hold[index] = np.nan
                self.losses.append(Lost(step, index, None, True))
                return None
        self.losses.append(Lost(step, index, succ, False))
        self._gone.append((index, succ))
        if self.nearest:
            lead = self.graph.leader if succ is None else succ
            self.shapes.regroup(step, self._alive(), lead)
            self.graph = self._slot_graph(lead)
        else:
            self.graph = self.graph.without(index, successor=succ)
        return succ

    def slot_events(self, since: int = 0) -> list[dict]:
        """The slot assignments made (from the ``since``-th on) as a run's events: kind
        ``slots``, the time, and the slot each drone flies (by id; its index among the
        slots its shape lists)."""
        ids = self.scenario.drone_ids
        return [{"kind": "slots", "t": t, "detail": "slots assigned",
                 "slots": {str(ids[i]): k for i, k in slot_of.items()}}
                for t, slot_of in self.shapes.assigned[since:]]

    def leaders(self, t: np.ndarray) -> np.ndarray:
        """The leader (an index; -1: none, all hold) at times ``t (T,)`` [s], through the
        losses so far."""
        lead = np.full(np.asarray(t).size, self.scenario.leader_index, dtype=np.int64)
        for q in self.losses:
            if q.hold or q.successor is not None:
                at = np.searchsorted(t, q.step * self.scenario.dt_s - 1e-9)
                lead[at:] = -1 if q.successor is None else q.successor
        return lead

    def due_losses(self, step: int) -> list[int]:
        """The drones (indices) that the scenario's ``[[loss]]`` takes at or before tick
        ``step`` and that are not lost yet: the engines lose them before the chunk from
        ``step``."""
        return [i for at, i in self._losses if at <= step and i not in self.lost]


@dataclass(frozen=True)
class Lost:
    """A drone lost: at tick ``step``, drone index ``index``; the leader's successor if it
    led and one took over (else None), and whether everyone holds from then on."""

    step: int
    index: int
    successor: int | None
    hold: bool

    def events(self, scenario: Scenario, detail: str) -> list[dict]:
        """As a run's events (:data:`swarm.analysis.rundir.LEADER_EVENTS` among them)."""
        ids, t = scenario.drone_ids, self.step * scenario.dt_s
        out = [{"kind": "drone_lost", "t": t, "drone_id": ids[self.index], "detail": detail}]
        if self.successor is not None:
            out.append({"kind": "leader_change", "t": t, "drone_id": ids[self.successor],
                        "detail": f"drone {ids[self.successor]} takes over from "
                                  f"{ids[self.index]}", "replaces": ids[self.index]})
        elif self.hold:
            out.append({"kind": "hold", "t": t, "drone_id": ids[self.index],
                        "detail": "leader lost: every drone holds position"})
        return out


@dataclass
class GuardLog:
    """What the safety filter did to each drone's commands (``N`` drones): how often the
    filter changed its command (``changed``) and for how long in all [s], the largest
    change [m/s^2], and how often the constraints could not all hold (``fallbacks``, the
    least-violating command flown). (Not how often it looked: the compiled loop shows it
    only the exchanges where a barrier nearly binds.)"""

    n: int
    changed: np.ndarray = field(init=False)
    changed_s: np.ndarray = field(init=False)
    largest_mps2: np.ndarray = field(init=False)
    fallbacks: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.changed, self.fallbacks = (np.zeros(self.n, dtype=np.int64) for _ in range(2))
        self.changed_s, self.largest_mps2 = np.zeros(self.n), np.zeros(self.n)
        self.spells: list[tuple[float, int]] = []  # (start [s], drone index), in order
        self._last_end = np.full(self.n, -np.inf)  # when each drone's last change ended [s]

    def spell_events(self, ids: Sequence[int], since: int = 0) -> list[dict]:
        """The spells (from the ``since``-th on) as a run's events, kind
        ``safety_filter``: what the live view shows from the states' flags."""
        return [{"kind": "safety_filter", "t": t, "drone_id": ids[i],
                 "detail": "the safety filter changes its command"}
                for t, i in self.spells[since:]]

    def add(self, i: int, got: safety.Filtered, a_nom: np.ndarray, span_s: float,
            t_s: float = 0.0) -> None:
        """Drone ``i``'s filter gave ``got`` for the command ``a_nom``, flown ``span_s``
        from ``t_s``; a change after a chunk without one begins a spell."""
        if got.status == safety.UNCHANGED:
            return
        if not t_s <= self._last_end[i] + 1e-9:
            self.spells.append((t_s, i))
        self._last_end[i] = t_s + span_s
        self.changed[i] += 1
        self.changed_s[i] += span_s
        change = float(np.linalg.norm(got.acceleration - a_nom))
        self.largest_mps2[i] = max(self.largest_mps2[i], change)
        self.fallbacks[i] += got.status == safety.FALLBACK

    def as_dict(self, ids: Sequence[int], which: Sequence[int] | None = None) -> dict:
        """JSON-ready: the swarm's totals, and per drone id (of the indices ``which``,
        default all; :func:`guard_totals`)."""
        which = range(self.n) if which is None else which
        return guard_totals({str(ids[i]): {
            "changed": int(self.changed[i]),
            "changed_s": float(self.changed_s[i]),
            "largest_change_mps2": float(self.largest_mps2[i]),
            "fallbacks": int(self.fallbacks[i])} for i in which})


def guard_totals(per: dict[str, dict]) -> dict:
    """What the safety filter did to the whole swarm, from each drone's figures (by drone
    id, as :meth:`GuardLog.as_dict` gives them; a launch gathers them from its drones):
    the counts and times summed, the largest change the largest."""
    return {"changed": sum(p["changed"] for p in per.values()),
            "changed_s": sum(p["changed_s"] for p in per.values()),
            "largest_change_mps2": max((p["largest_change_mps2"] for p in per.values()),
                                       default=0.0),
            "fallbacks": sum(p["fallbacks"] for p in per.values()), "drones": per}
