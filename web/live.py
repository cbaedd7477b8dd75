"""The live source: the drones on a bus, as the view reads them.

:class:`LiveSource` listens to a bus (anything with ``subscribe_states(callback)`` and
``watch_alive(callback)``: ``swarm.link.transport.ZenohBus``, an in-process bus), keeps the
newest message per drone and a rolling history, and counts late, duplicate and dropped
messages. Status bits are those of the wire format (``swarm.link.messages.Flags``); the
formation error is :func:`swarm.analysis.report.formation_errors` with the leader the messages
flag.

Why a tracker of its own, beside ``swarm.link.lockstep.StateInbox`` (a drone's lock-step
buffer, read on one thread, that files states by tick and keeps no counters of gaps) and
the launcher's ``Recorder`` (the newest tick per drone, for stall and loss detection):
the view needs what neither keeps (late, duplicate and dropped counts in units of each
drone's tick stride, a per-drone history ring at a bounded rate, liveliness and the
``CRASHED`` flag merged into one alive bit) and is fed on the transport's threads, where
``StateInbox`` expects one reading thread to file what it queued.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from swarm.analysis import report as swarm_report
from swarm.link.messages import Bit, Flags, StateMessage
from swarm.scenario import Scenario
from web.geometry import default_edges, drawn_edges
from web.model import Event, Frame, History, SourceStats, WindField, follower_rms, swarm_rms

__all__ = ["LiveSource", "formation_errors_at"]


def formation_errors_at(scenario: Scenario, t: np.ndarray, positions: np.ndarray,
                        drone_ids: Sequence[int], leader: np.ndarray) -> np.ndarray:
    """Formation error of some of a scenario's drones, by the definition of
    :func:`swarm.analysis.report.formation_errors`, with the leader given at each sample (a live
    view reads it from the messages' ``LEADER`` flag instead of inferring it).

    Args:
        scenario: the run's scenario (offsets, formation frame, path).
        t: (K,) simulation time [s].
        positions: (K, N, 3) positions of the drones ``drone_ids`` [m] (NaN: unknown).
        drone_ids: (N,) their ids; ids not in the scenario get NaN.
        leader: (K,) the leader's drone id at each sample.

    Returns:
        (K, N) [m]: zero for the leader; NaN where the leader or the drone is unknown.
    """
    t = np.atleast_1d(np.asarray(t, dtype=np.float64))
    pos = np.asarray(positions, dtype=np.float64)
    ids = [int(d) for d in drone_ids]
    sids = list(scenario.drone_ids)
    # Scatter into the scenario's drone order, NaN for drones not heard.
    full = np.full((len(t), len(sids), 3), np.nan)
    where = _index(sids)
    cols = np.array([where.get(d, -1) for d in ids], dtype=np.intp)
    known = cols >= 0
    full[:, cols[known]] = pos[:, known]
    lead = _columns(np.asarray(leader, dtype=np.int64).reshape(-1), where)
    err = swarm_report.formation_errors(scenario, t, full, leader=lead)
    out = np.full((len(t), len(ids)), np.nan)
    out[:, known] = err[:, cols[known]]
    return out


def _index(order: Sequence[int]) -> dict[int, int]:
    """Each drone id's column in ``order``."""
    return {int(d): j for j, d in enumerate(order)}


def _columns(drone_ids: np.ndarray, where: dict[int, int]) -> np.ndarray:
    """(K,) the column of each of ``drone_ids`` (K,) by ``where`` (:func:`_index`), -1
    where it is not there (looked up once per distinct id: a leader's id is the same for
    most samples)."""
    if len(drone_ids) and (drone_ids == drone_ids[0]).all():  # (np.unique costs more)
        return np.full(len(drone_ids), where.get(int(drone_ids[0]), -1), dtype=np.int64)
    distinct, back = np.unique(drone_ids, return_inverse=True)
    return np.array([where.get(int(d), -1) for d in distinct], dtype=np.int64)[back]


class _LiveFrame(Frame):
    """A live :class:`Frame` whose formation error is worked out when it is first read:
    the view's pose updates, 30 a second, never read it (it was most of a frame's work),
    the panel and the environment do."""

    _formation_of: Callable[[], np.ndarray] | None = None

    @property
    def formation(self) -> np.ndarray | None:
        late = self.__dict__.pop("_formation_of", None)
        if late is not None:
            self.__dict__["_formation"] = late()
        return self.__dict__.get("_formation")

    @formation.setter
    def formation(self, value: np.ndarray | None) -> None:
        self.__dict__["_formation"] = value


class _Ring:
    """Fixed-capacity ring buffer of rows (oldest overwritten)."""

    def __init__(self, capacity: int, width: int) -> None:
        self.data = np.zeros((capacity, width))
        self.count = 0

    def append(self, row: np.ndarray) -> None:
        self.data[self.count % len(self.data)] = row
        self.count += 1

    def __len__(self) -> int:
        return min(self.count, len(self.data))

    def first_t(self) -> float | None:
        """Column 0 of the oldest row kept (None: none yet)."""
        if not self.count:
            return None
        return float(self.data[(self.count - len(self)) % len(self.data), 0])

    def last_t(self) -> float | None:
        """Column 0 of the newest row (None: none yet)."""
        return float(self.data[(self.count - 1) % len(self.data), 0]) if self.count else None

    def since(self, t: float) -> np.ndarray:
        """(K, width) copies of the rows from the newest one at or before ``t`` (the
        oldest kept, if none is) to the newest: every row an interpolation from ``t``
        on needs. Column 0 is increasing time."""
        n, back = len(self), 8
        while True:  # (from the newest back: a live view asks for the last few rows)
            k = min(back, n)
            idx = (self.count - k + np.arange(k)) % len(self.data)
            if k == n or self.data[idx[0], 0] <= t:
                break
            back *= 4
        j = max(int(np.searchsorted(self.data[idx, 0], t, side="right")) - 1, 0)
        return self.data[idx[j:]]

    def rows(self, last: int | None = None, max_rows: int | None = None) -> np.ndarray:
        """(K, width) copies of the newest ``last`` rows (None: all kept), oldest first,
        thinned to at most ``max_rows`` (always keeping the newest)."""
        n = len(self) if last is None else min(last, len(self))
        step = 1 if max_rows is None else max(1, math.ceil(n / max_rows))
        age = np.arange(n - 1, -1, -step)[::-1]  # 0 = the oldest of the n
        return self.data[(self.count - n + age) % len(self.data)]


# history row layout: t, x, y, z, error, rotor x4
_H_T, _H_POS, _H_ERR, _H_ROT, _H_WIDTH = 0, slice(1, 4), 4, slice(5, 9), 9


@dataclass
class _DroneTrack:
    msg: Any
    tick: int
    stride: int = 0  # smallest tick increment seen [ticks], 0 until two messages
    alive: bool = True
    wall: float = 0.0
    ring: _Ring = field(default_factory=lambda: _Ring(1, _H_WIDTH))
    last_hist_t: float = -math.inf
    hist_bin: int | None = None  # the history_dt-wide bin of its newest history row
    received: int = 0  # its states accepted
    estimate: np.ndarray | None = None  # (4,) its LESOs' disturbance estimates, if sent
    sent_wall: float = 0.0  # the sender's wall clock on its newest state [s] (0: unknown)
    filtering: bool = False  # its last state said the safety filter changed its command


MAX_PENDING = 4096  # states queued before the transport's thread takes them itself


class _TakingLock:
    """The live source's lock: entered, it first takes the states that came since
    (``take()``, with the lock held), so whatever reads under it sees every state that
    arrived before, in order. The transport's thread only queues a state: the work on it
    is done in batches by the thread that reads (the view's, 30 times a second), where
    it costs less than on the transport's thread between that thread's other work."""

    def __init__(self, take: Callable[[], None]) -> None:
        self._lock = threading.Lock()
        self._take = take

    def __enter__(self) -> None:
        self._lock.acquire()
        try:
            self._take()
        except BaseException:
            self._lock.release()
            raise

    def __exit__(self, *exc: object) -> None:
        self._lock.release()


def _interp_rings(ts: np.ndarray, rings: list[np.ndarray]) -> np.ndarray:
    """(M, N, W): each of N drones' rows (K_i, W) interpolated at ``ts`` (M,) by
    :func:`_interp_rows`. Drones heard at the same ticks keep rows at the same times
    (:meth:`LiveSource._take`): then they are interpolated as one; else each drone
    finds its rows around ``ts`` and one gather takes them all."""
    t0 = rings[0][:, 0]
    if all(len(r) == len(t0) and np.array_equal(r[:, 0], t0) for r in rings[1:]):
        width = rings[0].shape[1]
        side = _interp_rows(ts, np.concatenate(rings, axis=1))  # (column 0: t0, as each)
        return side.reshape(len(ts), len(rings), width)
    rows = np.concatenate(rings)
    lo = np.empty((len(ts), len(rings)), dtype=np.intp)  # (rows' index, each drone's)
    hi = np.empty_like(lo)
    start = 0
    for i, r in enumerate(rings):
        k = len(r)
        j = np.minimum(np.maximum(np.searchsorted(r[:, 0], ts, side="right"), 1),
                       max(k - 1, 1))
        lo[:, i] = start + j - 1
        hi[:, i] = lo[:, i] + (k > 1)  # (one row: held flat)
        start += k
    t_lo, t_hi = rows[lo, 0], rows[hi, 0]
    w = (ts[:, None] - t_lo) / np.where(t_hi > t_lo, t_hi - t_lo, 1.0)
    w = np.minimum(np.maximum(w, 0.0), 1.0)[:, :, None]
    return rows[lo] * (1 - w) + rows[hi] * w


def _interp_rows(ts: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Rows (K, W) whose column 0 is increasing time, interpolated linearly at ts (M,),
    held flat outside; returns (M, W)."""
    t = rows[:, 0]
    if len(t) == 1:
        return np.repeat(rows, len(ts), axis=0)
    # (np.minimum and np.maximum: np.clip costs ten times as much on arrays this small)
    j = np.minimum(np.maximum(np.searchsorted(t, ts, side="right"), 1), len(t) - 1)
    t0, t1 = t[j - 1], t[j]
    w = np.minimum(np.maximum((ts - t0) / np.where(t1 > t0, t1 - t0, 1.0), 0.0), 1.0)
    w = w[:, None]
    return rows[j - 1] * (1 - w) + rows[j] * w


def _vector(value: Any, n: int) -> np.ndarray:
    if type(value) is np.ndarray and value.shape == (n,) and value.dtype == np.float64:
        return value  # (a decoded message's read-only array: kept as it is)
    arr = np.asarray(value, dtype=np.float64).reshape(-1)
    if arr.shape != (n,):
        raise ValueError(f"expected {n} values, got {arr.shape}")
    return arr


def _read_bus_stats(bus: Any) -> dict[str, Any]:
    stats = getattr(bus, "stats", None)
    if stats is None:
        return {}
    try:
        if callable(stats):
            stats = stats()
        if dataclasses.is_dataclass(stats) and not isinstance(stats, type):
            stats = dataclasses.asdict(stats)
        elif not isinstance(stats, dict):
            stats = dict(vars(stats))
    except Exception:  # a foreign object's counters must never break the view
        return {}
    return {str(k): v for k, v in stats.items() if isinstance(v, int | float | str)}


class LiveSource:
    """The newest state of each drone on a bus, and a rolling history for the charts.

    Callbacks arrive on the bus's transport thread; every read takes a lock and returns
    copies. A message is *late* if its tick is older than the newest seen from that
    drone and a *duplicate* if equal (``RESEND`` repeats included); both are ignored.
    *Dropped* counts the ticks missing between consecutive messages, in units of the
    drone's smallest tick increment seen so far. A drone is dead when the bus reports
    its liveliness lost or it sets the ``CRASHED`` flag.

    Args:
        bus: has ``subscribe_states(callback)`` and ``watch_alive(callback)``; its
            ``stats`` (attribute or method, dict or dataclass) is shown when present.
        drone_ids: the drones to show (None: every drone heard from).
        edges: formation edges (None: the scenario's graph, pinning to the leader
            included, :func:`swarm.analysis.report.graph_edges`; without a scenario a guess,
            :func:`web.geometry.default_edges`).
        controller: a name for the panel.
        wind_field: the shared wind field, to show wind arrows (None: no wind shown).
        leader: the leader until a message carries the ``LEADER`` flag (None: the
            scenario's, else the lowest id).
        scenario: the run's scenario, for the formation error (None: only the tracking
            error is known).
        history_s: how much history to keep [s].
        history_dt: the finest history spacing kept [s] (the charts and trails draw
            points 0.1 s apart).
        monitor: hear the bus's monitor copies (``subscribe_monitor``: every drone's states,
            at most ``MONITOR_HZ`` a second, what a mesh launch's launcher hears anyway)
            instead of the states themselves (``subscribe_states``).
        clock: wall clock [s] (for tests).
    """

    live = True

    def __init__(self, bus: Any, drone_ids: Iterable[int] | None = None, *,
                 edges: Sequence[tuple[int, int]] | None = None, controller: str = "live",
                 wind_field: WindField | None = None, leader: int | None = None,
                 scenario: Scenario | None = None, history_s: float = 60.0,
                 history_dt: float = 0.05, monitor: bool = False,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if history_s <= 0 or history_dt <= 0:
            raise ValueError(f"history_s and history_dt must be > 0, got {history_s}, "
                             f"{history_dt}")
        self.bus = bus
        self.controller = controller
        self.name = str(getattr(bus, "run_id", "live"))
        self.frame_points: np.ndarray | None = None  # (K, 3) the planned path, if known
        self._wanted = None if drone_ids is None else {int(i) for i in drone_ids}
        if edges is None and scenario is not None:
            edges = drawn_edges(swarm_report.graph_edges(scenario))
        self._edges_given = None if edges is None else [(int(a), int(b)) for a, b in edges]
        self._default_edges: tuple[tuple[int, ...], list[tuple[int, int]]] = ((), [])
        self._wind_field = wind_field
        self._capacity = math.ceil(history_s / history_dt) + 1
        self._history_dt = history_dt
        self._clock = clock
        # states heard and not yet taken: (state, wall clock when it came); appended on
        # the transport's thread, taken under the lock (deque: append and popleft are
        # atomic)
        self._pending: deque[tuple[Any, float]] = deque()
        self._lock = _TakingLock(self._take_pending)
        self._tracks: dict[int, _DroneTrack] = {}
        self._dead: set[int] = set()  # liveliness lost, possibly before any message
        self._stats = SourceStats()
        self._events: list[Event] = []
        self._leader: int | None = None
        self.scenario = scenario
        if leader is None and scenario is not None:
            leader = scenario.formation.leader
        self._leader_default = leader
        self._leader_changes: list[tuple[float, int]] = []  # (t, id) from the LEADER flag
        self._version = 0  # bumped by every change a frame shows
        self._frame_cache: tuple[int, Frame] | None = None
        self._t_latest = 0.0
        self._reports: dict[int, Any] = {}  # each drone's newest LinkReport
        # history's settled grid rows: (key, first grid index, rows, raw formation errors)
        self._grid: tuple[tuple, int, np.ndarray, np.ndarray] | None = None
        self._epoch = 0  # bumped by restart(): the grid kept is of another run
        (bus.subscribe_monitor if monitor else bus.subscribe_states)(self._on_state)
        bus.watch_alive(self._on_alive)
        if hasattr(bus, "subscribe_reports"):  # (a bus of the run's drones)
            bus.subscribe_reports(self._on_report)

    # -- bus callbacks (transport thread; the states are taken by the reader's)

    def _on_state(self, msg: Any) -> None:
        self._pending.append((msg, self._clock()))
        if len(self._pending) > MAX_PENDING:  # nobody reads: take them here
            with self._lock:  # (entering the lock is what takes them)
                pass

    def _take_pending(self) -> None:
        """Take every state heard since the last call, in order (with the lock held)."""
        pending = self._pending
        while pending:
            msg, wall = pending.popleft()
            self._take(msg, wall)

    def _take(self, msg: Any, wall: float) -> None:
        """One state heard at ``wall``: counted, kept, in the history (lock held)."""
        estimate: np.ndarray | None
        if type(msg) is StateMessage:  # (checked when it was made: no need to again)
            drone, tick, t, flags = msg.drone_id, msg.tick, msg.t, msg.flags
            state, ref, rotor = msg.state, msg.reference, msg.rotor_speed
            estimate, sent_wall = msg.disturbance, msg.wall_s
        else:  # (any object with those fields: a test's, another bus's)
            try:
                drone = int(msg.drone_id)
                tick = int(msg.tick)
                t = float(msg.t)
                flags = int(getattr(msg, "flags", 0))
                state = _vector(msg.state, 12)
                ref = _vector(msg.reference, 3)
                rotor = _vector(msg.rotor_speed, 4)
                estimate = getattr(msg, "disturbance", None)
                sent_wall = float(getattr(msg, "wall_s", 0.0) or 0.0)
            except (AttributeError, TypeError, ValueError):
                self._stats.malformed += 1
                return
        if self._wanted is not None and drone not in self._wanted:
            return
        track = self._tracks.get(drone)
        if track is None:
            track = _DroneTrack(msg=None, tick=tick, ring=_Ring(self._capacity, _H_WIDTH))
            track.alive = drone not in self._dead
            self._tracks[drone] = track
        else:
            if tick < track.tick:
                self._stats.late += 1
                return
            if tick == track.tick:
                self._stats.duplicate += 1
                return
            gap = tick - track.tick
            track.stride = gap if track.stride == 0 else min(track.stride, gap)
            self._stats.dropped += max(0, round(gap / track.stride) - 1)
        self._stats.received += 1
        track.received += 1
        track.estimate = estimate  # (copied when read)
        track.sent_wall = sent_wall
        self._version += 1
        track.tick = tick
        track.msg = (t, state, ref, rotor, flags)
        track.wall = wall
        self._t_latest = max(self._t_latest, t)
        if flags & Bit.CRASHED and track.alive:
            track.alive = False
            self._events.append(Event(t, "drone_lost", drone, "crashed flag"))
        filtering = bool(flags & Bit.FILTERED)
        if filtering and not track.filtering:  # (once a spell, not every state)
            self._events.append(Event(t, "safety_filter", drone,
                                      "the safety filter changes its command"))
        track.filtering = filtering
        if flags & Bit.LEADER and self._leader != drone:
            if self._leader is not None:
                self._events.append(Event(t, "leader_change", drone, "leader flag"))
            self._leader = drone
            self._leader_changes.append((t, drone))
        # A history row a bin of history_dt, the first state in it: drones heard at
        # the same ticks keep rows at the same times, whenever each was first heard
        hist_bin = math.floor(t / self._history_dt + 1e-9)
        if hist_bin != track.hist_bin or t < track.last_hist_t:
            row = np.empty(_H_WIDTH)
            row[_H_T] = t
            row[_H_POS] = state[0:3]
            row[_H_ERR] = math.dist(state[0:3], ref)  # tracking error
            row[_H_ROT] = rotor
            track.ring.append(row)
            track.last_hist_t, track.hist_bin = t, hist_bin

    def _on_report(self, msg: Any) -> None:
        """A drone's own account of its link (transport thread): the newest is kept."""
        with self._lock:
            old = self._reports.get(msg.drone_id)
            if old is None or msg.tick >= old.tick:
                self._reports[msg.drone_id] = msg

    def _on_alive(self, drone_id: int, alive: bool) -> None:
        drone = int(drone_id)
        if self._wanted is not None and drone not in self._wanted:
            return
        with self._lock:
            track = self._tracks.get(drone)
            was = track.alive if track is not None else drone not in self._dead
            if alive:
                self._dead.discard(drone)
            else:
                self._dead.add(drone)
            if track is not None:
                track.alive = bool(alive)
            self._version += 1
            if was and not alive:
                self._events.append(Event(self._t_latest, "drone_lost", drone,
                                          "liveliness lost"))
            elif alive and not was:
                self._events.append(Event(self._t_latest, "drone_back", drone,
                                          "liveliness regained"))

    def restart(self) -> None:
        """Forget every drone's messages, history and events (not the counters): the
        next messages, from tick 0 again, start a new run on the same view (a new
        episode of :mod:`swarm.env.formation_v0`)."""
        with self._lock:
            self._tracks.clear()
            self._dead.clear()
            self._events.clear()
            self._leader = None
            self._leader_changes.clear()
            self._frame_cache = None
            self._grid = None
            self._epoch += 1
            self._t_latest = 0.0
            self._version += 1

    # -- the Source interface

    @property
    def drone_ids(self) -> np.ndarray:
        with self._lock:
            return np.array(sorted(d for d, tr in self._tracks.items() if tr.msg is not None),
                            dtype=np.int64)

    @property
    def edges(self) -> list[tuple[int, int]]:
        if self._edges_given is not None:
            return self._edges_given
        frame = self.frame()
        if frame is None:
            return []
        ids = tuple(int(d) for d in frame.drone_ids)
        if self._default_edges[0] != ids:  # fixed once per drone set, from where they were
            self._default_edges = (ids, default_edges(ids, frame.positions))
        return self._default_edges[1]

    @property
    def has_wind(self) -> bool:
        return self._wind_field is not None

    @property
    def wind_field(self) -> WindField | None:
        return self._wind_field

    def set_wind_field(self, wind_field: WindField | None) -> None:
        """Show this wind from now on (a gust thrown from the cockpit joins the field)."""
        with self._lock:
            self._wind_field = wind_field
            self._version += 1

    @property
    def formation_note(self) -> str | None:
        return None if self.scenario is not None else "no scenario given to the live view"

    def _leaders_at(self, ts: np.ndarray, fallback: int) -> np.ndarray:
        """(K,) the leader's id at times ``ts`` (K,): the newest ``LEADER`` flag at or
        before each, else the first flagged (or ``fallback``)."""
        with self._lock:
            changes = list(self._leader_changes)
        if not changes:
            return np.full(len(ts), fallback, dtype=np.int64)
        times = np.array([c[0] for c in changes])
        ids = np.array([c[1] for c in changes], dtype=np.int64)
        k = np.searchsorted(times, ts, side="right") - 1
        return ids[np.maximum(k, 0)]

    def _formation(self, ts: np.ndarray, positions: np.ndarray, ids: Sequence[int],
                   alive: np.ndarray, leaders: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(K, N)`` formation errors and ``(K,)`` their RMS over the alive followers
        at ``ts`` (K,) for ``positions`` (K, N, 3) and ``alive`` (K, N); NaN without a
        scenario."""
        if self.scenario is None:
            return self._masked(np.full(positions.shape[:2], np.nan), alive, leaders, ids)
        return self._masked(formation_errors_at(self.scenario, ts, positions, ids, leaders),
                            alive, leaders, ids)

    def _masked(self, err: np.ndarray, alive: np.ndarray, leaders: np.ndarray,
                ids: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
        """Formation errors ``err`` (K, N) NaN where a drone is not ``alive`` (K, N), and
        ``(K,)`` their RMS over the alive followers of ``leaders`` (K,); NaN without a
        scenario."""
        k, n = err.shape
        if self.scenario is None:
            return np.full((k, n), np.nan), np.full(k, np.nan)
        err = np.where(alive, err, np.nan)
        return err, follower_rms(err, alive, _columns(leaders, _index(ids)))

    def frame(self, t: float | None = None) -> Frame | None:
        """The newest message of every drone (``t`` is ignored); None before any.

        The same object is returned until something new arrives (treat it as read-only).
        """
        with self._lock:
            if self._frame_cache is not None and self._frame_cache[0] == self._version:
                return self._frame_cache[1]
            version = self._version
            ids = sorted(d for d, tr in self._tracks.items() if tr.msg is not None)
            if not ids:
                return None
            rows = [self._tracks[d].msg for d in ids]
            alive = np.array([self._tracks[d].alive for d in ids], dtype=bool)
            leader = next((x for x in (self._leader, self._leader_default) if x is not None),
                          ids[0])
        # (np.array, not np.stack: a third of the time for a dozen short rows, 30 a second)
        state = np.array([r[1] for r in rows])
        t_now = max(r[0] for r in rows)
        wind = np.zeros((len(ids), 3))
        if self._wind_field is not None:
            wind = np.asarray(self._wind_field.velocity(t_now, state[:, 0:3]), dtype=float)
        frame = _LiveFrame(t=t_now, drone_ids=np.array(ids, dtype=np.int64), state=state,
                           reference=np.array([r[2] for r in rows]),
                           rotor_speed=np.array([r[3] for r in rows]), wind=wind,
                           alive=alive, leader=leader)
        if self.scenario is not None:
            frame.__dict__["_formation_of"] = lambda: self._formation(
                np.array([t_now]), state[None, :, 0:3], ids, alive[None],
                np.array([leader]))[0][0]
        with self._lock:
            self._frame_cache = (version, frame)
        return frame

    def history(self, t_end: float | None = None, window: float = 20.0,
                max_points: int = 200) -> History:
        """The last ``window`` seconds, resampled onto one time axis.

        Drones publish on their own clocks, so each drone's samples are interpolated
        linearly (held flat outside a drone's own samples) at the times of a fixed grid,
        the multiples of ``window / (max_points - 1)``, from the newest sample back:
        ``max_points`` of them at most, the last within one step of the newest sample.

        A grid point every drone has samples past is settled: its row is kept and not
        worked out again at the next call (the view asks five times a second, for a
        window of 200 points of which one or two are new).
        """
        dt = window / max(max_points - 1, 1)
        with self._lock:
            ids = sorted(d for d, tr in self._tracks.items() if tr.msg is not None)
            rings = [self._tracks[d].ring for d in ids]
            heard = [(r.first_t(), r.last_t()) for r in rings]
            alive = np.array([self._tracks[d].alive for d in ids], dtype=bool)
            epoch = self._epoch
        n = len(ids)
        spans = [(a, b) for a, b in heard if a is not None and b is not None]
        if n == 0 or len(spans) < n:
            return History.empty(n)
        newest = max(b for _, b in spans) if t_end is None else float(t_end)
        oldest = min(a for a, _ in spans)
        # (a lost drone's rows are final; a flying one's only up to its newest)
        flying = [b for (_, b), up in zip(spans, alive, strict=True) if up]
        settled_t = min(flying) if flying else newest
        m_lo = math.ceil(max(oldest, newest - window) / dt - 1e-9)
        m_hi = math.floor(newest / dt + 1e-9)
        fallback = next((x for x in (self._leader, self._leader_default) if x is not None),
                        ids[0])
        if m_hi < m_lo:  # (less than a grid step of history: its newest sample)
            ts = np.array([newest])
            cols, raw = self._resample(ts, ids, fallback)
        else:
            # (a drone lost or back, a new leader, a restart: its kept rows are of another
            # view of the run, and all are worked out anew once)
            key = (dt, tuple(ids), tuple(alive.tolist()), len(self._leader_changes), epoch)
            cols, raw = self._on_grid(key, m_lo, m_hi, dt, ids, fallback,
                                      math.floor(settled_t / dt + 1e-9))
            ts = np.arange(m_lo, m_hi + 1) * dt
        tracking = cols[:, :, _H_ERR]
        alive_k = np.broadcast_to(alive, tracking.shape)
        positions = cols[:, :, _H_POS]
        formation, formation_rms = self._masked(raw, alive_k, self._leaders_at(ts, fallback),
                                                ids)
        return History(t=ts, positions=positions, formation=formation,
                       formation_rms=formation_rms, tracking=tracking,
                       tracking_rms=swarm_rms(tracking, alive_k),
                       rotor_speed=cols[:, :, _H_ROT])

    def _on_grid(self, key: tuple, m_lo: int, m_hi: int, dt: float, ids: list[int],
                 fallback: int, m_settled: int) -> tuple[np.ndarray, np.ndarray]:
        """The rows (and raw formation errors) of grid points ``m_lo..m_hi``: the kept
        ones, and the rest worked out now; the settled ones (up to ``m_settled``) kept
        for the next call."""
        grid = self._grid  # (read once: another thread may replace it, never change it)
        kept = grid if grid is not None and grid[0] == key else None
        parts: list[tuple[np.ndarray, np.ndarray]] = []
        start = m_lo
        if kept is not None and kept[1] <= m_lo:
            _, m0, k_cols, k_raw = kept
            upto = min(m0 + len(k_cols) - 1, m_hi)
            if upto >= m_lo:
                parts.append((k_cols[m_lo - m0: upto - m0 + 1], k_raw[m_lo - m0: upto - m0 + 1]))
                start = upto + 1
        if start <= m_hi:
            parts.append(self._resample(np.arange(start, m_hi + 1) * dt, ids, fallback))
        cols = np.concatenate([c for c, _ in parts]) if len(parts) > 1 else parts[0][0]
        raw = np.concatenate([r for _, r in parts]) if len(parts) > 1 else parts[0][1]
        settled = min(m_settled, m_hi) - m_lo + 1
        self._grid = (key, m_lo, cols[:settled], raw[:settled]) if settled > 0 else None
        return cols, raw

    def _resample(self, ts: np.ndarray, ids: list[int], fallback: int
                  ) -> tuple[np.ndarray, np.ndarray]:
        """(K, N, width) the drones' rows interpolated at ``ts`` (K,), from the rows
        around them, and (K, N) their formation errors (NaN without a scenario; no
        alive mask)."""
        first = float(ts[0])
        with self._lock:
            rings = [self._tracks[d].ring.since(first) for d in ids]
        cols = _interp_rings(ts, rings)
        if self.scenario is None:
            return cols, np.full(cols.shape[:2], np.nan)
        # Formation error from the resampled positions: all drones on one time axis, so
        # each is measured against where the leader was at that same time.
        return cols, formation_errors_at(self.scenario, ts, cols[:, :, _H_POS], ids,
                                         self._leaders_at(ts, fallback))

    def path(self, drone_id: int, t_end: float | None = None, max_points: int = 400
             ) -> np.ndarray:
        """(K, 3) the kept path of one drone [m]."""
        with self._lock:
            track = self._tracks.get(int(drone_id))
            rows = (track.ring.rows(max_rows=max_points) if track is not None
                    else np.zeros((0, _H_WIDTH)))
        return rows[:, _H_POS]

    def events(self, t_end: float | None = None) -> list[Event]:
        with self._lock:
            return list(self._events)

    def stats(self) -> SourceStats:
        with self._lock:
            out = dataclasses.replace(self._stats)
        out.bus = _read_bus_stats(self.bus)
        return out

    def drone_detail(self, drone_id: int) -> dict[str, Any] | None:
        """What the view knows of one drone (the cockpit's drone panel; None: nothing
        heard yet): ``t``, ``tick``, ``alive``, ``position``, ``velocity``,
        ``reference``, ``tracking_error``, ``rotor_speed``, ``estimate`` (its LESOs'
        disturbance estimates: z, pitch, roll, yaw; None if not sent), ``flags``
        (names), ``received`` (its states the view took) and ``age_s`` (how old its
        newest state was by the sender's clock; None without one), ``heard_s_ago``
        (since it came, by the view's) and ``link`` (the drone's own newest
        :class:`swarm.link.messages.LinkReport`; None before one came)."""
        with self._lock:
            tr = self._tracks.get(int(drone_id))
            if tr is None or tr.msg is None:
                return None
            t, state, ref, rotor, flags = tr.msg
            out = {"t": t, "tick": tr.tick, "alive": tr.alive, "position": state[0:3].copy(),
                   "velocity": state[3:6].copy(), "reference": ref.copy(),
                   "tracking_error": float(np.linalg.norm(state[0:3] - ref)),
                   "rotor_speed": rotor.copy(),
                   "estimate": (None if tr.estimate is None
                                else np.array(tr.estimate, dtype=np.float64)),
                   "flags": [f.name for f in Flags if f.name and flags & f],
                   "received": tr.received, "heard_s_ago": self._clock() - tr.wall,
                   "age_s": time.time() - tr.sent_wall if tr.sent_wall > 0 else None,
                   "link": self._reports.get(int(drone_id))}
        return out

    def seconds_since_last_message(self) -> float | None:
        """Wall time since the newest message of any drone [s] (None before any)."""
        with self._lock:
            walls = [tr.wall for tr in self._tracks.values() if tr.msg is not None]
        return None if not walls else self._clock() - max(walls)
