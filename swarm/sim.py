"""The in-process engine: every drone of a scenario (or of a batch of scenarios) stepped
together in one JIT loop.

One tick (``dt``, 1 kHz by default), per drone: the wind at the drone's position, the
paper's test signal, the flight controller (:func:`swarm.control.cascade.cascade_kernel`)
and one RK4 step of the plant with rotor speeds and wind held over the step. Every
``comm_every`` ticks the formation references are recomputed from the states the
drones exchanged (:class:`References`): their positions, velocities and commanded
accelerations (the :func:`exchanged` rows). The distributed engine runs exactly these
pieces, one :class:`DroneSet` row per process, so the two agree to round-off.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numba
import numpy as np

from swarm import consensus, trajectory
from swarm.consensus import COUPLINGS
from swarm.control import kinds
from swarm.control.cascade import (
    G_SLOT,
    N_REF,
    S_ACC,
    ControllerConfig,
    cascade_kernel,
    initial_controller_state,
)
from swarm.control.kinds import TARGET
from swarm.dynamics import rk4_kernel
from swarm.envelope import BREACHES, breach_kernel
from swarm.envelope import DivergenceError as DivergenceError  # (where users look for it)
from swarm.logs import Logs
from swarm.scenario import Scenario
from swarm.slots import slot_kernel, slots_kernel
from swarm.trajectory import T_HEADING
from swarm.wind import WindField, paper_signal_kernel, wind_kernel

# Packed disturbance row: enabled, start [s], shifted (0/1), per-mass (0/1), scale, axis.
N_DIST = 6


# How a drone's reference derives from the trajectory rows over a chunk (``mode``), and
# what ``base (N_BASE,)`` holds for it:
REF_TRAJECTORY = 0  # its slot on the plan: base[0:3] its offset from the leader's
REF_CONSENSUS = 1  # pva: its slot + the talkers' mean deviation D, D', D'' (base[3:12])
REF_HOLD = 2  # a fixed position base[0:3]
REF_CONSENSUS_PV = 3  # pv: position base[0:3] moving with velocity base[3:6], and an
# acceleration feed-forward base[6:9] (zero: bench/disturbance_sharing.py sets one)
N_BASE = 12


@numba.njit(cache=True, error_model="numpy")
def _reference(traj, mode, base, j, dt, r, slot):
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
    else:  # hold a position
        for k in range(3):
            r[k] = base[k]
            r[3 + k] = 0.0
            r[6 + k] = 0.0


@numba.njit(cache=True, error_model="numpy")
def advance_kernel(x, c, g, p, plant, payload_t, traj, mode, base, dist, widx, wind_on,
                   wparams, wmodes, wgusts, env, halted, crash_step, crash_why, step0, dt,
                   log_every, log_x, log_ref, log_w, log_wind, log_d, log_u, log_sat,
                   sat_steps):
    """Advance ``M`` drones by ``traj.shape[1]`` ticks from global step ``step0``.

    Shapes: ``x (M, 12)``, ``c (M, N_CSTATE)``, ``g (M, N_GAINS)``, ``p (M, N_PARAMS)``
    the vehicle the controller's model knows, ``plant (M, 2, N_PARAMS)`` the one that
    flies before and after its payload is added at ``payload_t (M,)`` [s],
    ``traj (B, n, N_TRAJ)`` each scenario's trajectory rows, ``mode (M,)`` and
    ``base (M, N_BASE)`` how each drone's reference derives from them, ``dist (M, N_DIST)``,
    ``widx (M,)`` which scenario (wind field, trajectory) a drone belongs to,
    ``wind_on (B,)``, ``wparams/wmodes/wgusts`` stacked per scenario, ``env (B,
    N_ENVELOPE)`` each scenario's flight envelope. Logs row ``step // log_every`` when
    ``step % log_every == 0``: the state at the start of the tick and what was applied
    over it. A drone whose state leaves the envelope gets ``crash_step`` (the step it
    did) and ``crash_why`` (:data:`swarm.envelope.BREACHES`) and is stepped no more; nor
    is one ``halted``.
    """
    n = traj.shape[1]
    work = np.empty((5, 12))
    wind = np.zeros(3)
    accel = np.zeros(3)
    ref = np.empty(N_REF)
    slot = np.empty(9)
    tgt = np.empty(TARGET)
    w = np.empty(4)
    u = np.empty(4)
    d = np.empty(4)
    for m in range(x.shape[0]):
        if halted[m] or crash_step[m] >= 0:
            continue
        xm, cm, gm, pm, b = x[m], c[m], g[m], p[m], widx[m]
        for j in range(n):
            step = step0 + j
            t = step * dt
            if wind_on[b]:
                wind[0], wind[1], wind[2] = wind_kernel(t, xm[0], xm[1], xm[2], wparams[b],
                                                        wmodes[b], wgusts[b])
            accel[0] = accel[1] = accel[2] = 0.0
            if dist[m, 0] != 0.0 and t >= dist[m, 1]:
                tau = t - dist[m, 1] if dist[m, 2] != 0.0 else t
                a = dist[m, 4] * paper_signal_kernel(tau)
                if dist[m, 3] != 0.0:
                    a /= plant[m, 1 if t >= payload_t[m] else 0, 0]
                accel[int(dist[m, 5])] = a
            _reference(traj[b], mode[m], base[m], j, dt, ref, slot)
            flags = cascade_kernel(xm, ref, cm, gm, pm, dt, w, u, d, tgt)
            if flags != 0:
                sat_steps[m] += 1
            if step % log_every == 0:
                r = step // log_every
                if r < log_x.shape[0]:
                    log_x[r, m] = xm
                    log_ref[r, m] = ref[0:3]
                    log_w[r, m] = w
                    log_wind[r, m] = wind
                    log_d[r, m] = d
                    log_u[r, m] = u
                    log_sat[r, m] = flags
            rk4_kernel(xm, w, plant[m, 1 if t >= payload_t[m] else 0], wind, accel, dt, work)
            why = breach_kernel(xm, env[b])
            if why != 0:
                crash_step[m], crash_why[m] = step + 1, why
                break


def _disturbance_row(scenario: Scenario) -> np.ndarray:
    d = scenario.disturbance
    return np.array([float(d.enabled), d.start_s, float(d.time == "shifted"),
                     float(d.unit == "force"), d.scale, "xyz".index(d.axis)])


class DroneSet:
    """Plants and flight controllers of some drones of a batch of scenarios.

    Args:
        scenarios: the batch; all must share timing (dt, duration, log rate) and the wind
            field's structure (number of modes and gusts).
        controllers: flight-controller config per scenario (default: the scenario's).
        rows: ``(b, i)`` pairs, drone ``i`` of scenario ``b``, that this set owns
            (default: all of them, in order).
        log_folder: keep the logs in ``.npy`` files there (see :meth:`Logs.on_disk`).
    """

    def __init__(self, scenarios: Sequence[Scenario],
                 controllers: Sequence[ControllerConfig] | None = None,
                 rows: Sequence[tuple[int, int]] | None = None,
                 log_folder: Path | None = None) -> None:
        s0 = scenarios[0]
        for k, s in enumerate(scenarios):
            if (s.dt_s, s.steps, s.log_every) != (s0.dt_s, s0.steps, s0.log_every):
                raise ValueError(f"scenario {k} ({s.name}): a batch must share dt_s, "
                                 "duration_s and log_hz")
        self.scenarios = list(scenarios)
        self.controllers = list(controllers or [s.controller for s in scenarios])
        self.rows = list(rows if rows is not None else
                         [(b, i) for b, s in enumerate(scenarios) for i in range(len(s.drones))])
        self.dt = s0.dt_s
        self.step = 0
        m = len(self.rows)
        x0 = np.zeros((m, 12))
        for r, (b, i) in enumerate(self.rows):
            spec = scenarios[b].drones[i]
            x0[r, 0:3] = spec.initial_position_m
            x0[r, 8] = spec.initial_yaw_rad
        self.x = x0
        self.c = initial_controller_state(x0)
        self.g = np.stack([self.controllers[b].packed(scenarios[b].vehicle, self.dt)
                           for b, _ in self.rows])
        self.p = np.stack([scenarios[b].vehicle.packed for b, _ in self.rows])
        self.plant = np.stack([[v.packed for v in scenarios[b].plant.vehicles(
            scenarios[b].vehicle)] for b, _ in self.rows])
        self.payload_t = np.array([scenarios[b].plant.payload_at_s
                                   if scenarios[b].plant.payload_kg > 0 else np.inf
                                   for b, _ in self.rows])
        self._claim_python_controllers()
        self.dist = np.stack([_disturbance_row(scenarios[b]) for b, _ in self.rows])
        used = sorted({b for b, _ in self.rows})
        fields = {b: WindField(scenarios[b].wind, scenarios[b].seed) for b in used}
        packs = [fields[b].packed if b in fields else fields[used[0]].packed
                 for b in range(len(scenarios))]
        try:
            self.wparams = np.stack([q[0] for q in packs])
            self.wmodes = np.stack([q[1] for q in packs])
            self.wgusts = np.stack([q[2] for q in packs])
        except ValueError:
            raise ValueError("a batch must share the wind field's structure "
                             "(n_modes, number of gusts)") from None
        self.wind_on = np.array([_has_wind(s) for s in scenarios])
        self.env = np.stack([s.envelope.packed for s in scenarios])
        self.halted = np.zeros(m, dtype=np.bool_)  # not stepped any more
        self.crash_step = np.full(m, -1, dtype=np.int64)  # the step a drone crashed
        self.crash_why = np.zeros(m, dtype=np.int64)  # why (swarm.envelope.BREACHES)
        self.widx = np.array([b for b, _ in self.rows], dtype=np.int64)
        self.sat_steps = np.zeros(m, dtype=np.int64)
        rows_t, dt_log = s0.steps // s0.log_every, s0.log_every * self.dt
        self.logs = (Logs.empty(rows_t, m, dt_log) if log_folder is None
                     else Logs.on_disk(log_folder, rows_t, m, dt_log))
        # Plain ndarray views of the (possibly memory-mapped) logs: what the kernel
        # writes, and cheaper to index than np.memmap.
        self.views = Logs(**{k: np.asarray(v) for k, v in vars(self.logs).items()})

    def _claim_python_controllers(self) -> None:
        """One instance of a registered (Python) controller per drone that flies one, in
        a slot the kernel calls (freed with this set)."""
        rows = [r for r, (b, _) in enumerate(self.rows)
                if self.controllers[b].kind in kinds.registered()]
        loops = []
        for r in rows:
            b = self.rows[r][0]
            cfg, kind = self.controllers[b], kinds.registered()[self.controllers[b].kind]
            assert kind.factory is not None
            loops.append(kind.factory(cfg.params_of(cfg.kind), self.scenarios[b].vehicle,
                                      self.dt))
        for r, slot in zip(rows, kinds.claim_slots(self, loops), strict=True):
            self.g[r, G_SLOT] = slot

    def advance(self, traj: np.ndarray, mode: np.ndarray, base: np.ndarray) -> None:
        """Step every owned drone ``traj.shape[1]`` ticks.

        Args:
            traj: ``(B, n, N_TRAJ)`` each scenario's trajectory rows for these ticks.
            mode: ``(M,)`` one of the ``REF_*`` modes per owned drone.
            base: ``(M, N_BASE)`` what the mode reads (see the modes).
        """
        lg = self.views
        advance_kernel(self.x, self.c, self.g, self.p, self.plant, self.payload_t,
                       np.ascontiguousarray(traj),
                       np.ascontiguousarray(mode, dtype=np.int64), np.ascontiguousarray(base),
                       self.dist, self.widx, self.wind_on, self.wparams, self.wmodes,
                       self.wgusts, self.env, self.halted, self.crash_step, self.crash_why,
                       self.step, self.dt, self.scenarios[0].log_every,
                       lg.state, lg.reference, lg.rotor_speed, lg.wind,
                       lg.disturbance_estimate, lg.inputs, lg.saturation, self.sat_steps)
        self.step += traj.shape[1]

    def crashes(self) -> list[dict]:
        """The owned drones that left the flight envelope: ``{"row", "t", "reason"}`` each
        (``row`` an index into :attr:`rows`; ``t`` the time of the state that left it)."""
        return [{"row": int(r), "t": float(self.crash_step[r] * self.dt),
                 "reason": BREACHES[self.crash_why[r]]}
                for r in np.flatnonzero(self.crash_step >= 0)]

    def exchanged(self) -> np.ndarray:
        """What each owned drone tells its neighbours now ``(M, 9)``: position [m],
        velocity [m/s] and the commanded acceleration of its last sample [m/s^2]."""
        return np.concatenate((self.x[:, 0:6], self.c[:, S_ACC:S_ACC + 3]), axis=1)


def warm_up(scenario: Scenario) -> None:
    """Compile (or load from the cache) the engine's kernels for this scenario's types by
    stepping a throwaway copy of its first drone once; call it before timing matters."""
    one = DroneSet([scenario], rows=[(0, 0)])
    traj = trajectory.evaluate(scenario.trajectory, np.zeros(1))[None]
    one.advance(traj, np.zeros(1, dtype=np.int64), np.zeros((1, N_BASE)))


def _has_wind(s: Scenario) -> bool:
    w = s.wind
    return bool(w.mean_speed_mps > 0 or (w.turbulence != "none" and w.w20_mps > 0) or w.gusts)


@dataclass
class References:
    """Reference rows for one scenario's drones: the leader on its slot of the plan, the
    followers from consensus (``formation.law``), or, decentralised, each on its slot.

    Mutable on purpose: drones can be lost during a distributed run.
    """

    scenario: Scenario
    coupling: str = "consensus"
    graph: consensus.Graph = field(init=False)
    hold: np.ndarray | None = None  # (N, 3) everyone holds these positions (policy "hold")
    lost: set[int] = field(default_factory=set)  # indices of drones lost
    # Per follower, what it last heard: pva the talkers' mean deviation from their slots
    # (D, D', D''), NaN until it first hears someone; pv its reference (position,
    # velocity), its start until then.
    _held: np.ndarray = field(init=False)  # (N, 9)

    def __post_init__(self) -> None:
        if self.coupling not in COUPLINGS:
            raise ValueError(f"coupling: expected one of {COUPLINGS}, got {self.coupling!r}")
        self.graph = consensus.build_graph(self.scenario)
        self.law = self.scenario.formation.law
        n = len(self.scenario.drones)
        self._start = np.array([d.initial_position_m for d in self.scenario.drones],
                               dtype=float)
        self._held = np.full((n, 9), np.nan)
        if self.law == "pv":  # until a follower first hears someone, it holds its start
            self._held[:, 0:3], self._held[:, 3:6] = self._start, 0.0
        # Offsets from the first leader's: a successor keeps the formation where it was.
        self._rel = self.graph.offsets - self.graph.offsets[self.scenario.leader_index]
        self._step = 0  # the tick of the last update

    @property
    def chunk(self) -> int:
        """Ticks between reference updates."""
        followers = len(self.scenario.drones) > 1 and self.coupling == "consensus"
        return self.scenario.comm_every if followers else min(self.scenario.steps, 1000)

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
        traj = self._trajectory(step0, n)
        self._step = step0
        nd = len(self.scenario.drones)
        base = np.zeros((nd, N_BASE))
        if self.hold is not None:
            base[:, 0:3] = self.hold
            return traj, np.full(nd, REF_HOLD), base
        base[:, 0:3] = self._rel
        mode = np.full(nd, REF_TRAJECTORY)
        if self.coupling == "decentralised":
            return traj, mode, base
        followers = self.graph.followers()
        deviation = exchanged - self._slots(traj[0], range(nd))
        means, has = consensus.talker_means(self.graph, deviation[None], heard)
        for i in followers:
            mode[i], base[i] = self._follow(i, traj[0], means[0, i], bool(has[i]))
        return traj, mode, base

    def row(self, index: int, step0: int, n: int, exchanged: np.ndarray,
            heard: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`rows` for drone ``index`` alone, as a drone process needs it:
        ``(traj (n, N_TRAJ), mode (1,), base (1, N_BASE))``, row ``index`` of
        :meth:`rows` to round-off (it sums only over whom the drone hears; a test checks
        1e-13). Only drone ``index``'s held reference is updated."""
        traj = self._trajectory(step0, n)
        self._step = step0
        base = np.zeros((1, N_BASE))
        if self.hold is not None:
            base[0, 0:3] = self.hold[index]
            return traj, np.array([REF_HOLD]), base
        if self.coupling == "decentralised" or index == self.graph.leader:
            base[0, 0:3] = self._rel[index]
            return traj, np.array([REF_TRAJECTORY]), base
        js, wi = consensus.talker_weights(self.graph, index,
                                          None if heard is None else tuple(heard.tolist()))
        mean = wi @ (exchanged[js] - self._slots(traj[0], js)) if js.size else None
        mode, base[0] = self._follow(index, traj[0], mean, js.size > 0)
        return traj, np.array([mode]), base

    def _slots(self, row: np.ndarray, which: Sequence[int] | np.ndarray) -> np.ndarray:
        """Slot kinematics ``(K, 9)`` of drones ``which`` at trajectory row ``row``."""
        out = np.empty((len(which), 9))
        slots_kernel(row, self._rel[np.asarray(which, dtype=np.int64)], out)
        return out

    def _follow(self, i: int, row: np.ndarray, mean: np.ndarray | None, has: bool,
                ) -> tuple[int, np.ndarray]:
        """Follower ``i``'s mode and base from its talkers' mean deviation ``(9,)`` (if it
        ``has`` one), else from what it last heard."""
        base = np.zeros(N_BASE)
        if self.law == "pv":
            if has and mean is not None:
                slot = self._slots(row, [i])[0]
                self._held[i, 0:6] = slot[0:6] + mean[0:6]
            base[0:6] = self._held[i, 0:6]
            return REF_CONSENSUS_PV, base
        if has:
            self._held[i] = mean
        elif np.isfinite(self._held[i, 0]):
            self._held[i, 3:9] = 0.0  # keep the last deviation, without extrapolating it
        else:  # never heard anyone: stay where it started
            base[0:3] = self._start[i]
            return REF_HOLD, base
        base[0:3], base[3:12] = self._rel[i], self._held[i]
        return REF_CONSENSUS, base

    _BLOCK = 4096  # trajectory rows evaluated at a time

    def _trajectory(self, step0: int, n: int) -> np.ndarray:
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
        row = self._trajectory(self._step, 1)[0]
        out = self._slots(row, range(n))[:, 0:3]
        if self.coupling == "consensus":
            for i in self.graph.followers():
                if self.law == "pv":
                    out[i] = self._held[i, 0:3]
                elif np.isfinite(self._held[i, 0]):
                    out[i] += self._held[i, 0:3]
                else:
                    out[i] = self._start[i]
        return out

    def _evaluate(self, t: np.ndarray) -> np.ndarray:
        rows = trajectory.evaluate(self.scenario.trajectory, t)
        if self.scenario.formation.frame == "world":
            rows[:, T_HEADING:T_HEADING + 3] = 0.0
        return rows

    def lose(self, index: int) -> int | None:
        """Drop drone ``index`` from the graph; returns the new leader's index if the
        leader was lost and the policy names a successor, else None."""
        self.lost.add(index)
        if index != self.graph.leader:
            self.graph = self.graph.without(index)
            return None
        succ = self._successor(index)
        if self.scenario.formation.leader_loss == "hold" or succ is None:
            self.hold = self._last_references()
            self.hold[index] = np.nan
            return None
        self.graph = self.graph.without(index, successor=succ)
        return succ

    def _successor(self, lost: int) -> int | None:
        """The scenario's successor if it is still there, else the lowest index left."""
        named = self.scenario.formation.successor
        left = [i for i in range(self.graph.n) if i not in self.lost and i != lost]
        if named != -1 and self.scenario.drone_ids.index(named) in left:
            return self.scenario.drone_ids.index(named)
        return min(left) if left else None


@dataclass
class RunResult:
    """What one scenario's run produced (per drone in scenario order)."""

    scenario: Scenario
    controller: str  # "consensus_ladrc", "decentralised_pd", "ladrc", ...
    logs: Logs
    saturated_steps: np.ndarray  # (N,) ticks with any rotor limit binding
    events: list[dict] = field(default_factory=list)
    # Drones that left the flight envelope: {"drone_id", "t" [s], "reason"}; the run
    # stopped there (its logs end with NaN rows).
    crashes: list[dict] = field(default_factory=list)

    def crash_line(self) -> str | None:
        """One line naming the first crash, or None."""
        if not self.crashes:
            return None
        c = self.crashes[0]
        return (f"{self.scenario.name} ({self.controller}): drone {c['drone_id']} left the "
                f"flight envelope at t = {c['t']:.3f} s ({c['reason']}); the run stopped")


def controller_name(kind: str, coupling: str, n_drones: int) -> str:
    """``ladrc``/``pd`` for one drone, ``consensus_ladrc`` etc. for a formation."""
    return kind if n_drones == 1 else f"{coupling}_{kind}"


def simulate_batch(scenarios: Sequence[Scenario], kind: str | None = None,
                   coupling: str = "consensus") -> list[RunResult]:
    """Run a batch of structurally identical scenarios together (Monte Carlo).

    Args:
        scenarios: the batch (same drones count, timing, wind structure).
        kind: inner-loop controller ("ladrc" | "pd"), default: each scenario's.
        coupling: "consensus" | "decentralised".
    """
    ctrls = [s.controller if kind is None else _with_kind(s.controller, kind)
             for s in scenarios]
    drones = DroneSet(scenarios, ctrls)
    fly(drones, [References(s, coupling) for s in scenarios])
    n_of = [len(s.drones) for s in scenarios]
    starts = np.cumsum([0, *n_of])
    out = []
    for b, s in enumerate(scenarios):
        sl = slice(starts[b], starts[b + 1])
        sub = drones.logs.drones(sl)
        crashes = [{"drone_id": s.drone_ids[c["row"] - starts[b]], "t": c["t"],
                    "reason": c["reason"]} for c in drones.crashes()
                   if starts[b] <= c["row"] < starts[b + 1]]
        out.append(RunResult(s, controller_name(ctrls[b].kind, coupling, n_of[b]), sub,
                             drones.sat_steps[sl].copy(), crashes=crashes))
    return out


def fly(drones: DroneSet, refs: Sequence[References],
        adjust: Callable[[int, np.ndarray, np.ndarray], None] | None = None) -> None:
    """The in-process exchange loop, to the end of the run: every chunk, each scenario's
    references from the states its drones exchange (``refs[b]`` for scenario ``b``, whose
    drones are consecutive rows of ``drones``), then ``drones.advance`` over it. A crash
    ends its scenario's run, not the batch's. ``adjust(step, mode, base)`` may change the
    references before each advance (an experiment's hook)."""
    starts = np.cumsum([0, *[len(r.scenario.drones) for r in refs]])
    total = drones.scenarios[0].steps
    chunk = min(r.chunk for r in refs)
    step = drones.step
    while step < total and not drones.halted.all():
        n = min(chunk, total - step)
        kin = drones.exchanged()
        plans = [r.rows(step, n, kin[starts[b]:starts[b + 1]]) for b, r in enumerate(refs)]
        traj = np.stack([q[0] for q in plans])
        mode, base = np.concatenate([q[1] for q in plans]), np.concatenate([q[2] for q in plans])
        if adjust is not None:
            adjust(step, mode, base)
        drones.advance(traj, mode, base)
        step += n
        for c in drones.crashes():
            b = drones.widx[c["row"]]
            drones.halted[starts[b]:starts[b + 1]] = True


def simulate(scenario: Scenario, kind: str | None = None,
             coupling: str = "consensus") -> RunResult:
    """Run one scenario in-process; see :func:`simulate_batch`."""
    return simulate_batch([scenario], kind, coupling)[0]


def _with_kind(cfg: ControllerConfig, kind: str) -> ControllerConfig:
    return replace(cfg, kind=kind)
