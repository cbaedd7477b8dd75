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
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from swarm.analysis import report as swarm_report
from swarm.link.messages import Bit, Flags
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
    cols = [sids.index(d) if d in sids else -1 for d in ids]
    for j, c in enumerate(cols):
        if c >= 0:
            full[:, c] = pos[:, j]
    lead_ids = np.asarray(leader, dtype=np.int64).reshape(-1)
    lead = np.array([sids.index(int(d)) if int(d) in sids else -1 for d in lead_ids])
    err = swarm_report.formation_errors(scenario, t, full, leader=lead)
    out = np.full((len(t), len(ids)), np.nan)
    for j, c in enumerate(cols):
        if c >= 0:
            out[:, j] = err[:, c]
    return out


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
    received: int = 0  # its states accepted
    estimate: np.ndarray | None = None  # (4,) its LESOs' disturbance estimates, if sent
    sent_wall: float = 0.0  # the sender's wall clock on its newest state [s] (0: unknown)
    filtering: bool = False  # its last state said the safety filter changed its command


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
        self._lock = threading.Lock()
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
        (bus.subscribe_monitor if monitor else bus.subscribe_states)(self._on_state)
        bus.watch_alive(self._on_alive)
        if hasattr(bus, "subscribe_reports"):  # (a bus of the run's drones)
            bus.subscribe_reports(self._on_report)

    # -- bus callbacks (transport thread)

    def _on_state(self, msg: Any) -> None:
        try:
            drone = int(msg.drone_id)
            tick = int(msg.tick)
            t = float(msg.t)
            flags = int(getattr(msg, "flags", 0))
            state = _vector(msg.state, 12)
            ref = _vector(msg.reference, 3)
            rotor = _vector(msg.rotor_speed, 4)
        except (AttributeError, TypeError, ValueError):
            with self._lock:
                self._stats.malformed += 1
            return
        if self._wanted is not None and drone not in self._wanted:
            return
        with self._lock:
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
            track.estimate = getattr(msg, "disturbance", None)  # (copied when read)
            track.sent_wall = float(getattr(msg, "wall_s", 0.0) or 0.0)
            self._version += 1
            track.tick = tick
            track.msg = (t, state, ref, rotor, flags)
            track.wall = self._clock()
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
            if t >= track.last_hist_t + self._history_dt * 0.999 or t < track.last_hist_t:
                row = np.empty(_H_WIDTH)
                row[_H_T] = t
                row[_H_POS] = state[0:3]
                row[_H_ERR] = math.dist(state[0:3], ref)  # tracking error
                row[_H_ROT] = rotor
                track.ring.append(row)
                track.last_hist_t = t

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
        k, n = positions.shape[:2]
        if self.scenario is None:
            return np.full((k, n), np.nan), np.full(k, np.nan)
        err = formation_errors_at(self.scenario, ts, positions, ids, leaders)
        err = np.where(alive, err, np.nan)
        cols = {int(d): j for j, d in enumerate(ids)}
        lead = np.array([cols.get(int(d), -1) for d in leaders], dtype=np.int64)
        return err, follower_rms(err, alive, lead)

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
        state = np.stack([r[1] for r in rows])
        t_now = max(r[0] for r in rows)
        wind = np.zeros((len(ids), 3))
        if self._wind_field is not None:
            wind = np.asarray(self._wind_field.velocity(t_now, state[:, 0:3]), dtype=float)
        frame = _LiveFrame(t=t_now, drone_ids=np.array(ids, dtype=np.int64), state=state,
                           reference=np.stack([r[2] for r in rows]),
                           rotor_speed=np.stack([r[3] for r in rows]), wind=wind,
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
        linearly onto ``max_points`` evenly spaced times ending at the newest sample
        (held flat outside a drone's own samples).
        """
        last = math.ceil(window / self._history_dt) + 2  # rows are >= history_dt apart
        with self._lock:
            ids = sorted(d for d, tr in self._tracks.items() if tr.msg is not None)
            rings = {d: self._tracks[d].ring.rows(last) for d in ids}
            alive = np.array([self._tracks[d].alive for d in ids], dtype=bool)
        n = len(ids)
        rings = {d: r for d, r in rings.items() if len(r)}
        if len(rings) < n or n == 0:
            return History.empty(n)
        newest = max(r[-1, _H_T] for r in rings.values()) if t_end is None else float(t_end)
        oldest = min(r[0, _H_T] for r in rings.values())
        lo = max(oldest, newest - window)
        k = max_points if newest > lo else 1
        ts = np.linspace(lo, newest, k)
        cols = np.stack([_interp_rows(ts, rings[d]) for d in ids], axis=1)  # (k, n, width)
        tracking = cols[:, :, _H_ERR]
        alive_k = np.broadcast_to(alive, tracking.shape)
        positions = cols[:, :, _H_POS]
        # Formation error from the resampled positions: all drones on one time axis, so
        # each is measured against where the leader was at that same time.
        fallback = next((x for x in (self._leader, self._leader_default) if x is not None),
                        ids[0])
        formation, formation_rms = self._formation(ts, positions, ids, alive_k,
                                                   self._leaders_at(ts, fallback))
        return History(t=ts, positions=positions, formation=formation,
                       formation_rms=formation_rms, tracking=tracking,
                       tracking_rms=swarm_rms(tracking, alive_k),
                       rotor_speed=cols[:, :, _H_ROT])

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
