"""The batched core of the formation environments: ``B`` copies of one scenario (each its
own wind draw) stepped as one :class:`swarm.engine.sim.DroneSet`, with every per-agent quantity
an array over ``(B, N)``, and the per-decision arithmetic (errors, distances,
termination, reward, observations) compiled in :mod:`swarm.env.kernels`, so that a
decision costs a handful of calls whatever the number of agents and copies.
:mod:`swarm.env.formation_v0` (PettingZoo, ``B = 1``) and :mod:`swarm.env.vector` (``B``
copies) are thin views of it; the layouts of the
observation, the action, the state and the reward are documented in
:mod:`swarm.env.formation_v0`.

One decision is ``every = physics rate / decision_hz`` ticks. The references are
recomputed every ``comm_every`` ticks from the exchanged states exactly as
:func:`swarm.engine.sim.fly` does (the same :func:`swarm.formation.references.pva_rows_kernel`, the
same :func:`swarm.formation.references.reference_kernel` modes), so a zero correction flies
``swarm run`` to round-off. A decision shorter than an exchange period advances a slice
of the exchange's plan with its extrapolation re-based at the slice's start
(``D + D' tau + D'' tau^2 / 2`` evaluated there): the same reference, up to round-off.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from collections.abc import Sequence
from typing import Literal

import numpy as np
from gymnasium import spaces

from swarm.control.layout import CMD_ATTITUDE, CMD_REFERENCE, CMD_ROTORS, G_COMMAND, S_CMD
from swarm.control.layout import S_POS_OBS as _S_POS_OBS
from swarm.engine.logs import Logs
from swarm.engine.sim import DroneSet
from swarm.env.kernels import (
    R_ALIVE,
    R_CRASH,
    REASONS,
    correct_kernel,
    measure_kernel,
    observe_kernel,
    reward_kernel,
    terminate_kernel,
)
from swarm.formation import consensus
from swarm.formation.references import (
    N_BASE,
    REF_CONSENSUS,
    REF_CONSENSUS_PV,
    REF_TRAJECTORY,
    GuardLog,
    References,
    barrier_of,
    guard_rows,
    pva_rows_kernel,
)
from swarm.formation.slots import slots_kernel
from swarm.model.envelope import BREACHES
from swarm.model.wind import WindField
from swarm.model.wind.kernel import SOURCE_ALL, velocity_batch
from swarm.scenario import Safety, Scenario

ActionMode = Literal["reference", "attitude", "rotor"]
ACTION_MODES: tuple[ActionMode, ...] = ("reference", "attitude", "rotor")
_COMMAND = {"reference": CMD_REFERENCE, "attitude": CMD_ATTITUDE, "rotor": CMD_ROTORS}

# Observation bounds of the parts that have no physical limit of their own (clipped).
DISTURBANCE_BOUND = 100.0  # |LESO estimate| [m/s^2] (z, x, y) or [rad/s^2] (attitude)
WIND_BOUND_MPS = 60.0  # |air velocity| per axis [m/s]: beyond a violent storm
DISTURBANCE_WIDTH = 7  # z, theta, phi, psi channels, x, y observers, valid flag
STATE_WIDTH = 17  # per drone in the state (see formation_v0)


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """What an environment is built with (every option of ``formation_v0``)."""

    decision_hz: float = 50.0  # decisions per second [Hz]; divides the physics rate
    action_mode: ActionMode = "reference"
    max_cycles: int | None = None  # decisions per episode (default: the scenario's duration)
    k_neighbours: int | None = None  # neighbour slots observed (default min(6, N - 1))
    comm_radius_m: float | None = None  # observe any drone this close instead of the graph [m]
    observe_disturbance: bool = False  # add the LESO estimates
    observe_wind: bool = False  # add the air velocity at the drone
    coupling: Literal["consensus", "decentralised"] = "consensus"
    kind: str | None = None  # the inner loops (default: the scenario's controller.kind)
    max_correction_m: float = 1.0  # "reference": |correction| per axis at action 1 [m]
    tilt_limit_deg: float = 60.0  # a drone tilted further is terminated [deg]
    collision_distance_m: float | None = None  # default 2 arm lengths [m]
    min_separation_m: float | None = None  # separation penalty below it; default 4 arms [m]
    volume_margin_m: float = 5.0  # the volume: the planned slots' box grown by this [m]
    local_ratio: float = 0.5  # weight of an agent's own reward against the shared mean
    formation_weight: float = 1.0  # reward per metre of formation error [1/m]
    separation_weight: float = 1.0  # reward per unit of separation penalty
    effort_weight: float = 0.01  # reward per unit of (mean squared normalised) effort
    termination_penalty: float = 10.0  # reward lost on the decision an agent terminates
    # "cbf": the safety filter between the policy's reference and the cascade (action
    # mode "reference"; the scenario's formation.min_separation_m, safety_radius_m and
    # safety_rate_per_s); None: the scenario's formation.safety
    safety: Safety | None = None

    def __post_init__(self) -> None:
        if self.action_mode not in ACTION_MODES:
            raise ValueError(f"action_mode: expected one of {ACTION_MODES}, "
                             f"got {self.action_mode!r}")
        if self.coupling not in consensus.COUPLINGS:
            raise ValueError(f"coupling: expected one of {consensus.COUPLINGS}, "
                             f"got {self.coupling!r}")
        if not self.decision_hz > 0:
            raise ValueError(f"decision_hz: must be > 0, got {self.decision_hz}")
        if self.max_cycles is not None and self.max_cycles < 1:
            raise ValueError(f"max_cycles: must be >= 1, got {self.max_cycles}")
        if not 0.0 <= self.local_ratio <= 1.0:
            raise ValueError(f"local_ratio: must be in [0, 1], got {self.local_ratio}")
        if not 0.0 < self.tilt_limit_deg <= 180.0:
            raise ValueError(f"tilt_limit_deg: must be in (0, 180], got {self.tilt_limit_deg}")
        for name in ("max_correction_m", "volume_margin_m"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name}: must be >= 0, got {getattr(self, name)}")
        for name in ("comm_radius_m", "collision_distance_m", "min_separation_m"):
            v = getattr(self, name)
            if v is not None and not v > 0:
                raise ValueError(f"{name}: must be > 0, got {v}")
        if self.k_neighbours is not None and self.k_neighbours < 0:
            raise ValueError(f"k_neighbours: must be >= 0, got {self.k_neighbours}")
        if self.safety is not None and self.safety not in typing.get_args(Safety):
            raise ValueError(f"safety: expected one of {typing.get_args(Safety)}, "
                             f"got {self.safety!r}")


def decision_ticks(scenario: Scenario, decision_hz: float) -> int:
    """Physics ticks per decision; a ValueError unless ``decision_hz`` divides the rate."""
    rate = 1.0 / scenario.dt_s
    ratio = rate / decision_hz
    if decision_hz > rate * (1 + 1e-9) or abs(ratio - round(ratio)) > 1e-9:
        raise ValueError(f"decision_hz: must divide the physics rate {rate:g} Hz "
                         f"(1/dt_s of {scenario.name}), got {decision_hz:g}")
    return round(ratio)


class FormationCore:
    """``copies`` copies of ``scenario`` as arrays over ``(B, N)``.

    Args:
        scenario: any formation scenario.
        copies: ``B``, the copies stepped together (each its own wind seed).
        config: the options (:class:`EnvConfig`).
    """

    def __init__(self, scenario: Scenario, copies: int, config: EnvConfig) -> None:
        if copies < 1:
            raise ValueError(f"copies: must be >= 1, got {copies}")
        if scenario.formation.plan != "shared":  # (its plans are its own: see _plans)
            raise ValueError(f"formation.plan: the environment's drones all fly the plan "
                             f"({scenario.name} tells only its leader)")
        if scenario.leader.detours:
            raise ValueError(f"leader.detour: the environment does not fly the leader's "
                             f"detours ({scenario.name} has {len(scenario.leader.detours)}; "
                             "swarm run and swarm launch fly them)")
        if scenario.formation.changes or scenario.losses:
            raise ValueError(f"formation.change: the environment flies one shape, and loses "
                             f"drones only as they terminate ({scenario.name} has shape "
                             f"changes or [[loss]]; swarm run and swarm launch fly them)")
        self.config = cf = config
        self.every = decision_ticks(scenario, cf.decision_hz)
        wanted = cf.safety or scenario.formation.safety
        if wanted == "cbf" and cf.action_mode != "reference":
            raise ValueError(f"safety: the filter acts on a reference's command; action mode "
                             f"{cf.action_mode!r} commands the "
                             f"{'attitude' if cf.action_mode == 'attitude' else 'rotors'}")
        # The filter is the environment's own (after the policy's correction): the
        # references it builds filter nothing.
        scenario = dataclasses.replace(scenario, formation=dataclasses.replace(
            scenario.formation, safety="none"))
        if cf.kind is not None:
            scenario = dataclasses.replace(
                scenario, controller=dataclasses.replace(scenario.controller, kind=cf.kind))
        default_cycles = max(1, scenario.steps // self.every)
        self.max_cycles = cf.max_cycles if cf.max_cycles is not None else default_cycles
        ticks = max(self.max_cycles * self.every, scenario.comm_every)
        # The engine's logs are not read: one row, so that a big batch costs no memory.
        self.scenario = dataclasses.replace(scenario, duration_s=ticks * scenario.dt_s,
                                            log_hz=1.0 / (ticks * scenario.dt_s))
        s = self.scenario
        self.B, self.N = copies, len(s.drones)
        self.agents = tuple(f"drone_{i}" for i in s.drone_ids)
        v = s.vehicle
        self.hover_thrust_n = v.mass_kg * v.gravity_mps2  # m g [N]
        self.w_max = v.rotor_speed_max_rad_s  # [rad/s]
        self.tilt_cmd_rad = math.radians(s.controller.position.tilt_max_deg)
        self.collision_m = (cf.collision_distance_m if cf.collision_distance_m is not None
                            else 2.0 * v.arm_m)
        self.min_sep_m = (cf.min_separation_m if cf.min_separation_m is not None
                          else 4.0 * v.arm_m)
        self.k = (min(6, self.N - 1) if cf.k_neighbours is None
                  else min(cf.k_neighbours, self.N - 1))
        self._cos_tilt = math.cos(math.radians(cf.tilt_limit_deg))
        graph = consensus.build_graph(s)
        w, _ = consensus.weights(graph, None)
        self._graph_nb = (w > 0) | (w > 0).T  # talkers and listeners
        self._rel = graph.offsets - graph.offsets[s.leader_index]
        self._start = np.array([d.initial_position_m for d in s.drones], dtype=float)
        self._traj_src = References(s, cf.coupling)  # the trajectory rows (shared by copies)
        self.barrier = barrier_of(s) if wanted == "cbf" else None
        self._slot_rows = self._traj_src.trajectory_rows(0, 1)  # (warm the block cache)
        self.chunk = s.comm_every if cf.coupling == "consensus" else self.every
        self._volume()
        self._spaces()
        self._neutral = self._neutral_action()
        self._act_lo = self.action_space.low.astype(np.float64)
        self._act_hi = self.action_space.high.astype(np.float64)
        self._build_drones([s.seed] * copies)
        self.seeds = [s.seed] * copies
        # What each decision measures, written in place (see _measure, kernels).
        self.err = np.zeros((copies, self.N, 3))  # formation errors [m]
        self.dist = np.zeros((copies, self.N, self.N))  # distances [m], inf: a drone lost
        self._lead = np.full(copies, s.leader_index, dtype=np.int64)
        self._why = np.zeros((copies, self.N), dtype=np.int64)  # see kernels.REASONS
        self._reward_weights = np.array([cf.formation_weight, cf.separation_weight,
                                         cf.effort_weight, cf.termination_penalty,
                                         cf.local_ratio, self.min_sep_m])
        self.cycles = 0

    # ----------------------------------------------------------------- construction
    def _volume(self) -> None:
        """The bounded volume ``lo, hi (3,)`` [m]: every slot of the plan at every
        decision, and the starts, grown by the margin (and not below the ground)."""
        s, m = self.scenario, self.config.volume_margin_m
        ticks = np.arange(self.max_cycles + 1) * self.every
        pts = [self._start]
        for k in ticks[:: max(1, len(ticks) // 2000)]:
            pts.append(self._slots_at(int(k))[:, 0:3])
        allp = np.concatenate(pts)
        lo, hi = allp.min(axis=0) - m, allp.max(axis=0) + m
        hi = np.maximum(hi, lo + 1e-3)
        if s.envelope.ground_z_m is not None:
            lo[2] = max(lo[2], s.envelope.ground_z_m)
        self.lo, self.hi = lo, hi

    def _slots_at(self, step: int) -> np.ndarray:
        """Every drone's slot on the plan ``(N, 9)`` at tick ``step``."""
        row = self._traj_src.trajectory_rows(step, 1)[0]
        out = np.empty((self.N, 9))
        slots_kernel(row, self._rel, out)
        return out

    def _spaces(self) -> None:
        s, cf = self.scenario, self.config
        ext = self.hi - self.lo
        span = self._rel.max(axis=0) - self._rel.min(axis=0)
        vmax, rmax = s.envelope.speed_max_mps, s.envelope.rate_max_rad_s
        tilt = min(math.radians(cf.tilt_limit_deg), math.pi)
        own_lo = np.concatenate([self.lo, [-vmax] * 3, [-tilt] * 2, [-1.0, -1.0],
                                 [-rmax] * 3, -(ext + span), [0.0]])
        own_hi = np.concatenate([self.hi, [vmax] * 3, [tilt] * 2, [1.0, 1.0],
                                 [rmax] * 3, ext + span, [1.0]])
        nb_lo = np.concatenate([-ext, [-2 * vmax] * 3, [0.0]])
        nb_hi = np.concatenate([ext, [2 * vmax] * 3, [1.0]])
        lo: list[np.ndarray] = [own_lo, np.tile(nb_lo, self.k)]
        hi: list[np.ndarray] = [own_hi, np.tile(nb_hi, self.k)]
        if cf.observe_disturbance:
            lo.append(np.array([-DISTURBANCE_BOUND] * 6 + [0.0]))
            hi.append(np.array([DISTURBANCE_BOUND] * 6 + [1.0]))
        if cf.observe_wind:
            lo.append(np.full(3, -WIND_BOUND_MPS))
            hi.append(np.full(3, WIND_BOUND_MPS))
        self.obs_lo = np.concatenate(lo).astype(np.float32)
        self.obs_hi = np.concatenate(hi).astype(np.float32)
        self.observation_space = spaces.Box(self.obs_lo, self.obs_hi, dtype=np.float32)
        if cf.action_mode == "reference":
            self.action_space = spaces.Box(-1.0, 1.0, (3,), dtype=np.float32)
        elif cf.action_mode == "attitude":
            self.action_space = spaces.Box(-1.0, 1.0, (4,), dtype=np.float32)
        else:
            self.action_space = spaces.Box(0.0, 1.0, (4,), dtype=np.float32)
        st_lo = np.concatenate([own_lo[:16], [0.0]])  # the alive flag in place of progress
        st_hi = np.concatenate([own_hi[:16], [1.0]])
        self.state_lo = np.concatenate([np.tile(st_lo, self.N), [0.0]]).astype(np.float32)
        self.state_hi = np.concatenate([np.tile(st_hi, self.N), [1.0]]).astype(np.float32)
        self.state_space = spaces.Box(self.state_lo, self.state_hi, dtype=np.float32)

    def _neutral_action(self) -> np.ndarray:
        """The action that asks for nothing: no correction, hover thrust and level
        attitude, the hover rotor speed (what the effort term measures from)."""
        mode = self.config.action_mode
        if mode == "reference":
            return np.zeros(3)
        if mode == "attitude":
            return np.zeros(4)
        return np.full(4, self.scenario.vehicle.hover_rotor_speed_rad_s / self.w_max)

    def _build_drones(self, seeds: Sequence[int]) -> None:
        s = self.scenario
        self.drones = DroneSet([dataclasses.replace(s, seed=int(q)) for q in seeds])
        d = self.drones
        d.views = Logs(**{k: (v[:0] if isinstance(v, np.ndarray) and v.ndim > 1 else v)
                          for k, v in vars(d.views).items()})  # nothing logged
        d.g[:, G_COMMAND] = _COMMAND[self.config.action_mode]
        self._x0, self._c0 = d.x.copy(), d.c.copy()
        self._rebuild = bool(d.python_loops)  # Python controllers keep state of their own

    # ----------------------------------------------------------------------- episode
    def reset(self, seeds: Sequence[int]) -> np.ndarray:
        """Start every copy afresh, copy ``b`` in the wind of ``seeds[b]``; returns the
        observations ``(B, N, D)``."""
        self.seeds = [int(q) for q in seeds]
        d = self.drones
        if self._rebuild:
            self._build_drones(self.seeds)
            d = self.drones
        else:
            d.x[:], d.c[:] = self._x0, self._c0
            d.halted[:], d.crash_step[:], d.crash_why[:], d.sat_steps[:] = False, -1, 0, 0
            d.step, d.air[:], d.rotor[:] = 0, 0.0, 0.0
            for b, q in enumerate(self.seeds):  # (the gusts do not depend on the seed)
                params, modes, _ = WindField(self.scenario.wind, q).packed
                d.wparams[b], d.wmodes[b] = params, modes
        self.refs = [References(self.scenario, self.config.coupling) for _ in range(self.B)]
        self.guarded = [GuardLog(self.N) for _ in range(self.B)]  # the filter, per copy
        for r in self.refs[1:]:  # one graph object while nothing is lost: one group below
            r.graph = self.refs[0].graph
        self._held = np.full((self.B, self.N, 9), np.nan)
        self._plain = self.scenario.formation.law == "pva"
        self._plan: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._plan_step = 0
        self.alive = np.ones((self.B, self.N), dtype=bool)
        self.reason = np.zeros((self.B, self.N), dtype=np.int64)  # see REASONS
        self.cycles = 0
        self._action = np.broadcast_to(self._neutral, (self.B, self.N, self._neutral.size))
        self._measure()
        return self._observe()

    def step(self, actions: np.ndarray) -> dict[str, np.ndarray]:
        """One decision for every copy: ``actions (B, N, A)`` (rows of agents no longer
        alive are ignored). Returns ``obs (B, N, D)``, ``reward (B, N)``,
        ``terminated (B, N)`` (this decision), ``truncated`` (bool, all copies) and the
        reward's parts, ``closest_m`` ``(B, N)`` (the distance to the nearest other live
        drone [m], inf with none) and ``filtered`` ``(B, N)`` (the safety filter changed
        the drone's command during the decision)."""
        a = np.clip(np.asarray(actions, dtype=np.float64), self._act_lo, self._act_hi)
        a = np.where(self.alive[..., None], a, self._neutral)
        self._action = a
        self._command(a)
        before = self.alive.copy()
        changed = np.stack([g.changed for g in self.guarded])
        d, every = self.drones, self.every
        done = 0
        while done < every:
            o = d.step - self._plan_step
            if self._plan is None or o >= self.chunk:
                self._plan, self._plan_step, o = self._plans(d.step), d.step, 0
            n = min(self.chunk - o, every - done)
            traj, mode, base = self._plan
            mode, base = mode.copy(), base.copy()
            if o:
                _rebase(mode, base, o * d.dt)
            if self.config.action_mode == "reference":
                correct_kernel(mode, base, a.reshape(-1, 3), self.config.max_correction_m)
            if self.barrier is not None:
                self._guard(traj[:, o:o + n], mode, base)
            d.advance(traj[:, o:o + n], mode, base)
            done += n
        self.cycles += 1
        self._measure()
        new = self._terminate()
        parts = self._reward(before, new)
        obs = self._observe()
        closest = np.where(np.eye(self.N, dtype=bool), np.inf, self.dist).min(axis=2)
        filtered = np.stack([g.changed for g in self.guarded]) > changed
        return {"obs": obs, "terminated": new,
                "truncated": np.array(self.cycles >= self.max_cycles), **parts,
                "closest_m": closest, "filtered": filtered}

    def _guard(self, traj: np.ndarray, mode: np.ndarray, base: np.ndarray) -> None:
        """The safety filter on every live drone's row (``mode (M,)``, ``base (M,
        N_BASE)``, in place) over the ticks ``traj (B, n, N_TRAJ)``, each copy's drones
        against the others alive in it (:func:`swarm.formation.references.guard_rows`)."""
        assert self.barrier is not None
        kin = self.drones.exchanged().reshape(self.B, self.N, 9)
        pos, n = self.scenario.controller.position, self.N
        for b in range(self.B):
            guard_rows(self.barrier, pos.kp, pos.kd, self.drones.dt,
                       [(b * n + i, i) for i in range(n)], traj[b], mode, base, kin[b],
                       self.alive[b].copy(), self.guarded[b], self.drones.step * self.drones.dt)

    # ------------------------------------------------------------------- references
    def _command(self, a: np.ndarray) -> None:
        mode, c = self.config.action_mode, self.drones.c
        flat = a.reshape(-1, a.shape[-1])
        if mode == "attitude":
            c[:, S_CMD] = self.hover_thrust_n * (1.0 + flat[:, 0])
            c[:, S_CMD + 1:S_CMD + 3] = flat[:, 1:3] * self.tilt_cmd_rad
            c[:, S_CMD + 3] = flat[:, 3] * math.pi
        elif mode == "rotor":
            c[:, S_CMD:S_CMD + 4] = flat * self.w_max

    def _plans(self, step: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every copy's ``(traj (B, chunk, N_TRAJ), mode (M,), base (M, N_BASE))`` from
        tick ``step``, as :meth:`References.rows` gives them."""
        B, N = self.B, self.N
        traj = self._traj_src.trajectory_rows(step, self.chunk)
        traj_b = (traj[None] if B == 1  # (a view: one copy needs no copies)
                  else np.ascontiguousarray(np.broadcast_to(traj, (B, *traj.shape))))
        if self.config.coupling == "decentralised":
            base = np.zeros((B, N, N_BASE))
            base[:, :, 0:3] = self._rel
            return traj_b, np.full(B * N, REF_TRAJECTORY), base.reshape(B * N, N_BASE)
        kin = self.drones.exchanged().reshape(B, N, 9)
        simple = [b for b in range(B) if self._plain and self.refs[b].hold is None]
        modes = np.empty((B, N), dtype=np.int64)
        bases = np.empty((B, N, N_BASE))
        if simple:
            self._pva_rows(traj[0], kin, simple, modes, bases)
        if len(simple) < B:
            for b in sorted(set(range(B)) - set(simple)):
                _, modes[b], bases[b] = self.refs[b].rows(step, self.chunk, kin[b])
        return traj_b, modes.reshape(-1), bases.reshape(B * N, N_BASE)

    def _pva_rows(self, row: np.ndarray, kin: np.ndarray, which: list[int],
                  modes: np.ndarray, bases: np.ndarray) -> None:
        """:meth:`References.rows` (law ``pva``) for the copies ``which``, grouped by
        graph so that each group is one :func:`pva_rows_kernel` call."""
        groups: dict[int, list[int]] = {}
        for b in which:
            groups.setdefault(id(self.refs[b].graph), []).append(b)
        for bs in groups.values():
            graph = self.refs[bs[0]].graph
            plan = (row, self._rel, self._start, *consensus.talker_lists(graph),
                    graph.follower_index)
            if len(bs) == self.B:  # all copies in one group (nothing lost): in place
                pva_rows_kernel(kin, *plan, self._held, modes, bases)
                continue
            idx = np.array(bs)
            held = self._held[idx]
            m, base = np.empty((len(bs), self.N), np.int64), np.empty((len(bs), self.N, N_BASE))
            pva_rows_kernel(np.ascontiguousarray(kin[idx]), *plan, held, m, base)
            self._held[idx], modes[idx], bases[idx] = held, m, base

    # ------------------------------------------------------------------ measurements
    def _measure(self) -> None:
        """Positions, formation errors and distances after the last decision."""
        B, N = self.B, self.N
        self.x = self.drones.x.reshape(B, N, 12)
        if self.alive.all():
            lead = self._lead
        else:  # a copy that lost drones may have a new leader, or none (all hold)
            lead = np.array([r.graph.leader if r.hold is None else -1 for r in self.refs])
        slots = np.ascontiguousarray(self._slots_at(self.drones.step)[:, 0:3])
        measure_kernel(self.x, slots, lead, self.alive, self.err, self.dist)
        for b in np.flatnonzero(lead < 0):  # the formation holds where it stood
            hold = self.refs[b].hold
            assert hold is not None
            self.err[b] = self.x[b, :, 0:3] - np.nan_to_num(hold)

    # ------------------------------------------------------------------- termination
    def _terminate(self) -> np.ndarray:
        """Which live agents terminate now ``(B, N)``; halts their drones and drops them
        from their copy's graph."""
        d = self.drones
        crashed = (d.crash_step >= 0).reshape(self.B, self.N)
        if not terminate_kernel(self.x, self.dist, crashed, self.alive, self.collision_m,
                                self._cos_tilt, self.lo, self.hi, self._why):
            return np.zeros((self.B, self.N), dtype=bool)
        new = self._why != R_ALIVE
        self.reason = np.where(new, self._why, self.reason)
        self.alive &= ~new
        d.halted[:] = ~self.alive.reshape(-1)
        for b, i in zip(*np.nonzero(new), strict=True):
            r = self.refs[b]
            r._held[:] = self._held[b]  # (what a formation told to hold keeps)
            if i not in r.lost:
                r.lose(int(i))  # the next exchange plans without it
        self._measure()
        return new

    def reasons(self, b: int, i: int) -> str:
        """Why agent ``i`` of copy ``b`` terminated ("" while alive)."""
        code = int(self.reason[b, i])
        if code == R_CRASH:
            return "crash: " + BREACHES[int(self.drones.crash_why[b * self.N + i])]
        return REASONS[code]

    # ------------------------------------------------------------------------ reward
    def _reward(self, before: np.ndarray, new: np.ndarray) -> dict[str, np.ndarray]:
        parts = {name: np.empty((self.B, self.N)) for name in (
            "formation_error_m", "separation_penalty", "effort", "reward_own",
            "reward_shared", "reward")}
        reward_kernel(self.err, self.dist, self._action, self._neutral, before, new,
                      self._reward_weights, *parts.values())
        return parts

    # ------------------------------------------------------------------ observations
    def _observe(self) -> np.ndarray:
        """Observations ``(B, N, D)`` float32, inside the space (see formation_v0)."""
        cf = self.config
        extra = [p for p, on in ((self._disturbance, cf.observe_disturbance),
                                 (self._wind, cf.observe_wind)) if on]
        more = (np.concatenate([f() for f in extra], axis=2) if extra
                else np.empty((self.B, self.N, 0)))
        obs = np.empty((self.B, self.N, self.obs_lo.size), dtype=np.float32)
        radius = np.inf if cf.comm_radius_m is None else cf.comm_radius_m
        observe_kernel(self.x, self.err, self.cycles / self.max_cycles, self.dist,
                       self._graph_nb, radius, self.k, more, self.obs_lo, self.obs_hi, obs)
        return obs

    def _disturbance(self) -> np.ndarray:
        """The LESOs' total-disturbance estimates ``(B, N, 7)``: ``z3`` of the z, theta,
        phi, psi channels, then of the x, y position observers, and 1 where all are
        there and finite (0, and zeros, where a kind has no LESO, in "rotor" mode, or
        where an estimate is not finite)."""
        s, c = self.scenario, self.drones.c.reshape(self.B, self.N, -1)
        out = np.zeros((self.B, self.N, DISTURBANCE_WIDTH))
        has_leso = s.controller.kind in ("ladrc", "mpc") and self.config.action_mode != "rotor"
        if not has_leso:
            return out
        out[:, :, 0:4] = c[:, :, 2:12:3]
        if s.controller.position.observer_omega_o is not None:
            out[:, :, 4] = c[:, :, _S_POS_OBS + 2]
            out[:, :, 5] = c[:, :, _S_POS_OBS + 5]
        ok = np.asarray(np.isfinite(out[:, :, 0:6]).all(axis=2))
        out[:, :, 0:6] = np.where(ok[..., None], out[:, :, 0:6], 0.0)
        out[:, :, 6] = ok
        return out

    def _wind(self) -> np.ndarray:
        """The air velocity at each drone ``(B, N, 3)`` [m/s] (zero where the scenario
        has no wind)."""
        d, out = self.drones, np.zeros((self.B, self.N, 3))
        t = d.step * d.dt
        pos = np.nan_to_num(self.x[:, :, 0:3])
        shared = not any(g.drones for g in self.scenario.wind.gusts)
        for b in range(self.B):
            if d.wind_every[b] > 0:
                flat = np.ascontiguousarray(pos[b])
                if shared:  # (every drone meets every gust: one call for the copy)
                    velocity_batch(float(t), flat, d.wparams[b], d.wmodes[b],
                                   d.wgusts[b * self.N], SOURCE_ALL, out[b])
                    continue
                for i in range(self.N):  # (each drone its own gusts: DroneSet.wgusts)
                    velocity_batch(float(t), flat[i:i + 1], d.wparams[b], d.wmodes[b],
                                   d.wgusts[b * self.N + i], SOURCE_ALL, out[b, i:i + 1])
        return out

    def state(self) -> np.ndarray:
        """The centralised critic's state ``(B, S)`` float32 (see formation_v0)."""
        x = self.x
        per = np.concatenate([x[:, :, 0:8], np.sin(x[:, :, 8:9]), np.cos(x[:, :, 8:9]),
                              x[:, :, 9:12], self.err, self.alive[..., None]], axis=2)
        prog = np.full((self.B, 1), self.cycles / self.max_cycles)
        out = np.concatenate([per.reshape(self.B, -1), prog], axis=1).astype(np.float32)
        np.nan_to_num(out, copy=False, nan=0.0)
        return np.clip(out, self.state_lo, self.state_hi)


def _rebase(mode: np.ndarray, base: np.ndarray, tau: float) -> None:
    """Re-base a plan's extrapolations at ``tau`` [s] after its exchange (a decision that
    starts between exchanges): the same reference from there, up to round-off."""
    cons = mode == REF_CONSENSUS
    b = base[cons]
    b[:, 3:6] += b[:, 6:9] * tau + 0.5 * b[:, 9:12] * tau * tau
    b[:, 6:9] += b[:, 9:12] * tau
    base[cons] = b
    pv = mode == REF_CONSENSUS_PV
    base[pv, 0:3] += base[pv, 3:6] * tau
