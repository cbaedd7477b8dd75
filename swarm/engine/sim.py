"""The in-process engine: every drone of a scenario (or of a batch of scenarios) stepped
together in one JIT loop (:mod:`swarm.engine.loops`), and the exchange loop around it
(:func:`fly`: compiled where it can be, else in Python).

One tick (``dt``, 1 kHz by default), per drone: the wind at the drone's position (sampled
at ``wind.sample_hz`` and held between samples), the paper's test signal, the flight
controller (:func:`swarm.control.cascade.cascade_kernel`) and one RK4 step of the plant
with rotor speeds and wind held over the step. Every ``comm_every`` ticks the formation
references are recomputed from the states the drones exchanged
(:class:`swarm.formation.references.References`): their positions, velocities and commanded
accelerations (the :func:`exchanged` rows). The distributed engine runs exactly these
pieces, one :class:`DroneSet` row per process, so the two agree to round-off.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, TypeVar

import numba
import numpy as np

from swarm.control import kinds
from swarm.control.config import ControllerConfig, initial_controller_state
from swarm.control.layout import G_SLOT
from swarm.control.mpc import Mpc
from swarm.engine.logs import Logs
from swarm.engine.loops import (
    advance_kernel,
    advance_parallel_kernel,
    exchanged_kernel,
    fly_kernel,
)
from swarm.formation import consensus
from swarm.formation.consensus import Coupling
from swarm.formation.references import N_BASE, References
from swarm.formation.steering import Steering, recorded
from swarm.model.dynamics import N_STATE
from swarm.model.envelope import BREACHES
from swarm.model.envelope import DivergenceError as DivergenceError  # (where users look for it)
from swarm.model.wind import WindField
from swarm.model.wind.gusts import gusts_for
from swarm.scenario import Scenario
from swarm.setpoints import Setpoint

# Packed disturbance row: enabled, start [s], shifted (0/1), per-mass (0/1), scale, axis.
N_DIST = 6

# From how many drones DroneSet.advance runs the parallel kernel on all threads: below
# it, waking the threads costs more than they gain (bench/engine.py measures both sides).
PARALLEL_MIN_DRONES = 64

T = TypeVar("T")


def on_threads(threads: int, outer: int, run: Callable[..., T], *args: Any) -> T:
    """``run(*args)`` with numba's parallel regions on ``threads`` threads, where that is
    fewer than its ``outer`` count (what ``numba.get_num_threads()`` gave), and on all
    ``outer`` after (a plain call: it sits on every small set's advance)."""
    if threads >= outer:
        return run(*args)
    numba.set_num_threads(threads)
    try:
        return run(*args)
    finally:
        numba.set_num_threads(outer)


def _disturbance_row(scenario: Scenario, index: int) -> np.ndarray:
    """Drone ``index``'s packed disturbance row (:data:`N_DIST`): off for a drone that
    ``disturbance.drones`` leaves out."""
    d = scenario.disturbance
    on = d.enabled and d.covers(scenario.drones[index].id)
    return np.array([float(on), d.start_s, float(d.time == "shifted"),
                     float(d.unit == "force"), d.scale, "xyz".index(d.axis)])


def _plant_rows(scenario: Scenario, index: int) -> tuple[np.ndarray, float]:
    """Drone ``index``'s true vehicle before and after its payload ``(2, N_PARAMS)``, and
    when the payload is added [s] (inf: never). A drone that ``plant.drones`` leaves out
    flies the model's vehicle, with no payload."""
    plant, model = scenario.plant, scenario.vehicle
    if not plant.covers(scenario.drones[index].id):
        return np.stack([model.packed, model.packed]), np.inf
    before, after = plant.vehicles(model)
    return (np.stack([before.packed, after.packed]),
            plant.payload_at_s if plant.payload_kg > 0 else np.inf)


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
        x0 = np.zeros((m, N_STATE))
        for r, (b, i) in enumerate(self.rows):
            spec = scenarios[b].drones[i]
            x0[r, 0:3] = spec.initial_position_m
            x0[r, 8] = spec.initial_yaw_rad
        self.x = x0
        self.g = np.stack([self.controllers[b].packed(scenarios[b].vehicle, self.dt)
                           for b, _ in self.rows])
        self.c = initial_controller_state(x0)
        for r, (b, _) in enumerate(self.rows):
            self.c[r] = self.controllers[b].initial_state(x0[r:r + 1], self.g[r:r + 1])[0]
        self.p = np.stack([scenarios[b].vehicle.packed for b, _ in self.rows])
        plants = [_plant_rows(scenarios[b], i) for b, i in self.rows]
        self.plant = np.stack([q[0] for q in plants])
        self.payload_t = np.array([q[1] for q in plants])
        self._claim_python_controllers()
        # Threads for the parallel kernel; None: by the drone count (see threads()).
        self.parallel_threads: int | None = None
        self.dist = np.stack([_disturbance_row(scenarios[b], i) for b, i in self.rows])
        self._pack_wind(scenarios)
        # The air velocity each drone last sampled, held between samples (zero without
        # wind).
        self.air = np.zeros((m, 3))
        self.rotor = np.zeros((m, 4))  # each drone's rotor speeds over its last tick [rad/s]
        self.env = np.stack([s.envelope.packed for s in scenarios])
        self.halted = np.zeros(m, dtype=np.bool_)  # not stepped any more
        self.crash_step = np.full(m, -1, dtype=np.int64)  # the step a drone crashed
        self.crash_why = np.zeros(m, dtype=np.int64)  # why (swarm.model.envelope.BREACHES)
        self.widx = np.array([b for b, _ in self.rows], dtype=np.int64)
        self.sat_steps = np.zeros(m, dtype=np.int64)
        rows_t, dt_log = s0.steps // s0.log_every, s0.log_every * self.dt
        self.logs = (Logs.empty(rows_t, m, dt_log) if log_folder is None
                     else Logs.on_disk(log_folder, rows_t, m, dt_log))
        # Plain ndarray views of the (possibly memory-mapped) logs: what the kernel
        # writes, and cheaper to index than np.memmap.
        self.views = Logs(**{k: np.asarray(v) for k, v in vars(self.logs).items()})

    def _pack_wind(self, scenarios: Sequence[Scenario]) -> None:
        """The wind fields of ``scenarios`` as the kernels read them, and the ticks per
        wind sample (0 where no wind blows)."""
        used = sorted({b for b, _ in self.rows})
        fields = {b: WindField(scenarios[b].wind, scenarios[b].seed) for b in used}
        packs = [fields[b].packed if b in fields else fields[used[0]].packed
                 for b in range(len(scenarios))]
        try:
            self.wparams = np.stack([q[0] for q in packs])
            self.wmodes = np.stack([q[1] for q in packs])
            # per drone: a gust that names drones (gust.drones) hits only those
            self.wgusts = np.stack([gusts_for(packs[b][2], scenarios[b].wind.gusts,
                                              scenarios[b].drones[i].id) for b, i in self.rows])
        except ValueError:
            raise ValueError("a batch must share the wind field's structure "
                             "(n_modes, number of gusts)") from None
        self.wind_every = np.array([s.wind_every if s.wind.blows else 0 for s in scenarios],
                                   dtype=np.int64)

    def amend_wind(self, scenarios: Sequence[Scenario]) -> None:
        """Fly the wind of ``scenarios`` from now on: the batch's, with gusts added that
        have not blown yet (:func:`swarm.actions.amend`). The rest of the field is the
        same (its seed and modes), so the wind so far is what it would have been."""
        self.scenarios = list(scenarios)
        self._pack_wind(self.scenarios)

    def _claim_python_controllers(self) -> None:
        """One instance of a registered (Python) controller per drone that flies one, in
        a slot the kernel calls (freed with this set)."""
        rows = [r for r, (b, _) in enumerate(self.rows)
                if self.controllers[b].kind in (*kinds.registered(), "mpc")]
        loops: list[object] = []
        for r in rows:
            b = self.rows[r][0]
            cfg, vehicle = self.controllers[b], self.scenarios[b].vehicle
            if cfg.kind == "mpc":  # its QP, solved in Python
                loops.append(Mpc(cfg.mpc, cfg.position.tilt_max_deg, vehicle))
                continue
            kind = kinds.registered()[cfg.kind]
            assert kind.factory is not None
            loops.append(kind.factory(cfg.params_of(cfg.kind), vehicle, self.dt))
        self.python_loops = dict(zip(rows, loops, strict=True))  # by row (stats, after a run)
        for r, slot in zip(rows, kinds.claim_slots(self, loops), strict=True):
            self.g[r, G_SLOT] = slot

    def advance(self, traj: np.ndarray, mode: np.ndarray, base: np.ndarray) -> int:
        """Step every owned drone ``traj.shape[1]`` ticks; returns how many crashed on the
        way (see :meth:`crashes`).

        Args:
            traj: ``(B, n, N_TRAJ)`` each scenario's trajectory rows for these ticks.
            mode: ``(M,)`` one of the ``REF_*`` modes per owned drone.
            base: ``(M, N_BASE)`` what the mode reads (see the modes).
        """
        args = self.kernel_args(traj, mode, base)
        if len(self.rows) == 1 and self.parallel_threads is None:  # (see threads)
            crashed = advance_kernel(*args)
        else:
            outer = numba.get_num_threads()
            threads = self.threads(outer)
            if threads == 0:
                crashed = advance_kernel(*args)
            else:
                crashed = on_threads(threads, outer, advance_parallel_kernel, *args)
        self.step += traj.shape[1]
        return int(crashed)

    def kernel_args(self, traj: np.ndarray, mode: np.ndarray, base: np.ndarray) -> tuple:
        """The arguments of :func:`advance_kernel` for these references (see
        :meth:`advance`), from tick :attr:`step`."""
        lg = self.views
        return (self.x, self.c, self.g, self.p, self.plant, self.payload_t,
                np.ascontiguousarray(traj), np.ascontiguousarray(mode, dtype=np.int64),
                np.ascontiguousarray(base), self.dist, self.widx, self.wind_every,
                self.air, self.rotor, self.wparams, self.wmodes, self.wgusts, self.env, self.halted,
                self.crash_step, self.crash_why, self.step, self.dt,
                self.scenarios[0].log_every, lg.state, lg.reference, lg.rotor_speed,
                lg.wind, lg.disturbance_estimate, lg.inputs, lg.saturation, self.sat_steps)

    def threads(self, outer: int | None = None) -> int:
        """How many threads :meth:`advance` steps the drones on: :attr:`parallel_threads`
        if set, else all of numba's (``NUMBA_NUM_THREADS``) from
        :data:`PARALLEL_MIN_DRONES` drones, one below; 0 (the serial kernel) for a set
        with a Python controller. ``outer``: numba's thread count, if the caller has it.

        On one thread the parallel kernel is faster than the serial one (``bench/engine.py``
        prints both), by more than narrowing numba's thread count for the call costs,
        even on a three-drone chunk of 20 ticks. A set of one drone (a drone process's)
        has nothing to share out, and the serial kernel's call costs less than the
        parallel one's (``bench/engine.py``'s one-drone row prints both), so it runs that
        (and :meth:`advance` reads no thread count for it)."""
        if self.python_loops:
            return 0
        if self.parallel_threads is not None:
            return self.parallel_threads
        if len(self.rows) == 1:
            return 0
        outer = numba.get_num_threads() if outer is None else outer
        return outer if len(self.rows) >= PARALLEL_MIN_DRONES else 1

    def crashes(self) -> list[dict]:
        """The owned drones that left the flight envelope: ``{"row", "t", "reason"}`` each
        (``row`` an index into :attr:`rows`; ``t`` the time of the state that left it)."""
        return [{"row": int(r), "t": float(self.crash_step[r] * self.dt),
                 "reason": BREACHES[self.crash_why[r]]}
                for r in np.flatnonzero(self.crash_step >= 0)]

    def exchanged(self) -> np.ndarray:
        """What each owned drone tells its neighbours now ``(M, 9)``: position [m],
        velocity [m/s] and the commanded acceleration of its last sample [m/s^2]."""
        out = np.empty((len(self.rows), 9))
        exchanged_kernel(self.x, self.c, out)
        return out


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
    # What Python parts of the controllers report (the mpc kind's QP solve times), per
    # drone that has one.
    controller_stats: list[dict] = field(default_factory=list)
    steering: Steering | None = None  # the setpoints applied, and their counts
    # The formation's leader at each logged sample (T,), a drone index (-1: none, all
    # hold). The in-process engine never changes it (a crash ends its run); a launch's
    # follows the changes its drones recorded (swarm.analysis.rundir.leader_column).
    leader: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    # What the safety filter did (swarm.formation.references.GuardLog.as_dict); None
    # without one.
    safety: dict | None = None
    # The drones lost, (exchange tick, index) in order: where formation.assign =
    # "nearest" re-assigned the slots (the analysis' planned offsets follow). None: the
    # scenario's [[loss]].
    losses: list[tuple[int, int]] | None = None

    def __post_init__(self) -> None:
        if self.leader.size == 0:
            self.leader = np.full(self.logs.t.shape[0], self.scenario.leader_index,
                                  dtype=np.int64)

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
                   coupling: Coupling = "consensus",
                   steering: Sequence[Sequence[Setpoint]] | None = None) -> list[RunResult]:
    """Run a batch of structurally identical scenarios together (Monte Carlo).

    Args:
        scenarios: the batch (same drones count, timing, wind structure).
        kind: inner-loop controller ("ladrc" | "pd"), default: each scenario's.
        coupling: "consensus" | "decentralised".
        steering: per scenario, setpoints to apply at their ticks (default: each one's
            recorded steering, ``leader.steering``, if it has one).
    """
    ctrls = [s.controller if kind is None else _with_kind(s.controller, kind)
             for s in scenarios]
    drones = DroneSet(scenarios, ctrls)
    setpoints = steering or [recorded(s) for s in scenarios]
    pilots = [Steering(s, sp) if sp else None
              for s, sp in zip(scenarios, setpoints, strict=True)]
    refs = [References(s, coupling, steering=p) for s, p in zip(scenarios, pilots, strict=True)]
    fly(drones, refs)
    return results(drones, refs, ctrls, coupling, pilots)


def results(drones: DroneSet, refs: Sequence[References], ctrls: Sequence[ControllerConfig],
            coupling: Coupling, pilots: Sequence[Steering | None]) -> list[RunResult]:
    """Each scenario's :class:`RunResult` once ``drones`` have flown ``refs`` (the
    scenario of each as its references fly it: with a live run's actions)."""
    scenarios = [r.scenario for r in refs]
    n_of = [len(s.drones) for s in scenarios]
    starts = np.cumsum([0, *n_of])
    out = []
    for b, s in enumerate(scenarios):
        sl = slice(starts[b], starts[b + 1])
        sub = drones.logs.drones(sl)
        crashes = [{"drone_id": s.drone_ids[c["row"] - starts[b]], "t": c["t"],
                    "reason": c["reason"]} for c in drones.crashes()
                   if starts[b] <= c["row"] < starts[b + 1]]
        stats = [lp.stats() for r, lp in drones.python_loops.items()
                 if starts[b] <= r < starts[b + 1] and hasattr(lp, "stats")]
        r = refs[b]
        events = sorted([*(ev for q in r.losses for ev in q.events(s, "[[loss]] in the scenario")),
                         *r.slot_events(), *r.guarded.spell_events(s.drone_ids)],
                        key=lambda e: e["t"])
        out.append(RunResult(s, controller_name(ctrls[b].kind, coupling, n_of[b]), sub,
                             drones.sat_steps[sl].copy(), events=events, crashes=crashes,
                             controller_stats=stats, steering=pilots[b],
                             leader=r.leaders(sub.t),
                             losses=[(q.step, q.index) for q in r.losses],
                             safety=None if r.barrier is None
                             else r.guarded.as_dict(s.drone_ids)))
    return out


def fly(drones: DroneSet, refs: Sequence[References],
        adjust: Callable[[int, np.ndarray, np.ndarray], None] | None = None) -> None:
    """The in-process exchange loop, to the end of the run: every chunk, each scenario's
    references from the states its drones exchange (``refs[b]`` for scenario ``b``, whose
    drones are consecutive rows of ``drones``), then ``drones.advance`` over it. A crash
    ends its scenario's run, not the batch's. ``adjust(step, mode, base)`` may change the
    references before each advance (an experiment's hook)."""
    if drones.halted.all():
        return
    if adjust is None and (packed := _compiled_exchange(drones, refs)) is not None:
        _fly_compiled(drones, refs, packed)
        return
    chunk = min(r.chunk for r in refs)
    while drones.step < drones.scenarios[0].steps and not drones.halted.all():
        fly_chunk(drones, refs, chunk, adjust)


def fly_chunk(drones: DroneSet, refs: Sequence[References], chunk: int,
              adjust: Callable[[int, np.ndarray, np.ndarray], None] | None = None) -> None:
    """One chunk of :func:`fly`'s Python loop (at most ``chunk`` ticks): the scenario's
    losses due now, the references from the states exchanged, the drones advanced over
    it; a crash halts its scenario's drones."""
    starts = np.cumsum([0, *[len(r.scenario.drones) for r in refs]])
    step = drones.step
    n = min(chunk, drones.scenarios[0].steps - step)
    for b, r in enumerate(refs):
        for i in r.due_losses(step):  # (taken away: its logs end here)
            drones.halted[starts[b] + i] = True
            r.lose(i, step)
    kin = drones.exchanged()
    if len(refs) == 1:  # (the same rows as below, without the copies)
        traj, mode, base = refs[0].rows(step, n, kin)
        traj = traj[None]
    else:
        plans = [r.rows(step, n, kin[starts[b]:starts[b + 1]])
                 for b, r in enumerate(refs)]
        traj = np.stack([q[0] for q in plans])
        mode = np.concatenate([q[1] for q in plans])
        base = np.concatenate([q[2] for q in plans])
    if adjust is not None:
        adjust(step, mode, base)
    if drones.advance(traj, mode, base):  # (no crash: no one newly halted)
        _halt_crashed(drones, starts)


def _halt_crashed(drones: DroneSet, starts: np.ndarray) -> None:
    """A crash ends its scenario's run: halt the drones (rows ``starts[b]:starts[b +
    1]``) of every scenario ``b`` that has a crashed one."""
    for c in drones.crashes():
        b = drones.widx[c["row"]]
        drones.halted[starts[b]:starts[b + 1]] = True


# Trajectory rows (copies x ticks) that one fly_kernel call takes, at most (at least one
# chunk's): the block of ticks it flies between two returns to Python.
_BLOCK_ROWS = 1 << 16


def _compiled_exchange(drones: DroneSet, refs: Sequence[References]) -> tuple | None:
    """What :func:`fly_kernel` needs about ``refs``, packed per copy, where it can fly
    them: compiled controllers only, copies of one size in scenario order, each under
    the ``pva`` law or decentralised, with no drone lost and nothing held. None: the
    Python loop flies them (the ``pv`` law, a formation told to hold, an ``adjust``
    hook, steering, followers not told the plan)."""
    sizes = {len(r.scenario.drones) for r in refs}
    if (drones.python_loops or len(sizes) != 1 or len({r.chunk for r in refs}) != 1
            or any(r.hold is not None or r.lost or r.steering is not None or r.plan != "shared"
                   or r.scenario.formation.changes or r.scenario.losses
                   or (r.coupling == "consensus" and r.law != "pva") for r in refs)):
        return None
    n = sizes.pop()
    if drones.rows != [(b, i) for b in range(len(refs)) for i in range(n)]:
        return None
    lists = [consensus.talker_lists(r.graph) for r in refs]
    followers = [r.plan_followers for r in refs]
    edges = max(1, *(len(q[1]) for q in lists))
    talker = np.zeros((len(refs), edges), dtype=np.int64)
    weight = np.zeros((len(refs), edges))
    follow = np.zeros((len(refs), max(1, *(f.size for f in followers))), dtype=np.int64)
    for b, ((_, t, w), f) in enumerate(zip(lists, followers, strict=True)):
        talker[b, :t.size], weight[b, :w.size], follow[b, :f.size] = t, w, f
    return (np.stack([r._rel for r in refs]), np.stack([r._start for r in refs]),
            np.stack([q[0] for q in lists]), talker, weight, follow,
            np.array([f.size for f in followers], dtype=np.int64),
            np.stack([r._held for r in refs]))


def _fly_compiled(drones: DroneSet, refs: Sequence[References], packed: tuple) -> None:
    """:func:`fly` through :func:`fly_kernel`, a block of ticks a call, on the threads
    :meth:`DroneSet.threads` names (at least one: the kernel is the parallel one)."""
    held = packed[-1]
    total, chunk = drones.scenarios[0].steps, refs[0].chunk
    block = chunk * max(1, _BLOCK_ROWS // (len(refs) * chunk))
    # The drone of each copy on a detour (-1: none); nothing is lost or held here, so the
    # same one all along.
    lead = np.array([-1 if (i := r.detour_flier) is None else i for r in refs],
                    dtype=np.int64)
    # Per copy, the safety filter's parameters (radius 0: no filter): the kernel hands a
    # chunk in which a barrier nearly binds to the Python loop, which filters the commands.
    guard = np.zeros((len(refs), 5))
    for b, r in enumerate(refs):
        if r.barrier is not None:
            pos = r.scenario.controller.position
            guard[b] = (r.barrier.radius_m, r.barrier.rate_per_s, r.barrier.min_separation_m,
                        pos.kp, pos.kd)

    def run() -> None:
        while drones.step < total and not drones.halted.all():
            step = drones.step
            n = min(block, total - step)
            traj = np.stack([r.trajectory_rows(step, n) for r in refs])
            mode = np.empty(len(drones.rows), dtype=np.int64)
            base = np.empty((len(drones.rows), N_BASE))
            firsts = step + chunk * np.arange(-(-n // chunk))  # each chunk's first tick
            detour = np.stack([r.detour_at(firsts) for r in refs])
            args = (*drones.kernel_args(traj, mode, base), chunk, *packed, lead, detour, guard)
            done, crashed, near = fly_kernel(*args)
            drones.step += done
            for b, r in enumerate(refs):
                r._held[:] = held[b]
                if done:
                    r._step = step + (done - 1) // chunk * chunk
            if crashed:
                _halt_crashed(drones, np.arange(len(refs) + 1) * len(refs[0].scenario.drones))
            elif near:  # drones within a safety radius: this chunk's filter is Python's
                fly_chunk(drones, refs, chunk)
                for b, r in enumerate(refs):
                    held[b] = r._held

    outer = numba.get_num_threads()
    on_threads(max(1, drones.threads(outer)), outer, run)


def simulate(scenario: Scenario, kind: str | None = None, coupling: Coupling = "consensus",
             steering: Sequence[Setpoint] = ()) -> RunResult:
    """Run one scenario in-process; see :func:`simulate_batch`. ``steering``: setpoints
    to apply at their ticks (a run's ``steering.jsonl``, :func:`swarm.setpoints.read`;
    default: the scenario's recorded steering, if any); the result's ``steering`` is what
    was applied."""
    return simulate_batch([scenario], kind, coupling, [steering] if steering else None)[0]


def _with_kind(cfg: ControllerConfig, kind: str) -> ControllerConfig:
    return replace(cfg, kind=kind)
