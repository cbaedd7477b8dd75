"""What the web view shows, as plain arrays: frames and chart windows from a run or a bus.

Two sources sit behind one interface (:class:`Source`):

* :class:`ReplaySource` reads a run directory (``trajectory.npz``, ``manifest.json``,
  ``events.jsonl``, ``scenario.toml``) and answers for any simulation time; the app owns
  the playback clock.
* :class:`LiveSource` listens to a bus (anything with ``subscribe_states(callback)`` and
  ``watch_alive(callback)``, see ``swarm/transport.py``), keeps the newest message per
  drone and a rolling history, and counts late, duplicate and dropped messages.

:class:`CompareSource` holds the replay sources of a compare run directory (one per
controller of ``swarm.compare.CONTROLLERS`` whose sub-directory exists).

Conventions (those of the run directory): inertial frame, z up, metres; per-drone state
``[x, y, z, vx, vy, vz, theta, phi, psi, p_theta, p_phi, p_psi]`` with theta pitch,
phi roll, psi yaw [rad] and body attitude ``R = Rz(psi) Ry(theta) Rx(phi)`` (ZYX Euler).

Two error measures, as ``metrics.json`` and ``compare.json`` define them (the definitions
live in ``swarm``; this module imports them rather than restating them):

* formation error (the default): the distance of drone i from its slot relative to the
  *current* leader's *actual* position, ``|p_i - (p_L + o_i - o_L)|`` with ``o`` the
  scenario's offsets as they stand in the world (turning with the path when
  ``formation.frame = "path"``, :func:`swarm.slots.world_offsets`); zero for the leader,
  NaN for a drone not alive or while there is no leader (:func:`swarm.report.formation_errors`).
  Its swarm RMS is over the alive followers, as in ``compare.json``. It needs the
  scenario: a run directory's ``scenario.toml``, or the scenario given to the live source.
* tracking error: ``|p_i - r_i|``, each drone against its own position reference; its
  swarm RMS is over the alive drones.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from swarm import metrics
from swarm import report as swarm_report
from swarm.compare import CONTROLLERS
from swarm.messages import Flags
from swarm.scenario import Scenario, load_scenario

__all__ = [
    "COMPARE_CONTROLLERS",
    "FORMATION",
    "TRACKING",
    "CompareSource",
    "Event",
    "Frame",
    "History",
    "LiveSource",
    "ReplaySource",
    "RunFormatError",
    "Source",
    "SourceStats",
    "WindField",
    "default_edges",
    "formation_errors_at",
    "is_compare_dir",
    "load_events",
    "load_source",
    "quat_wxyz_from_euler",
    "swarm_rms",
    "tracking_errors",
]

# Status bits of a state message (swarm.messages.Flags).
FLAG_LEADER = int(Flags.LEADER)
FLAG_CRASHED = int(Flags.CRASHED)
FLAG_RESEND = int(Flags.RESEND)

COMPARE_CONTROLLERS: tuple[str, ...] = tuple(CONTROLLERS)
"""The sub-directories a compare run directory may hold, in display order."""

FORMATION = "formation"  # the error measures a source offers (see above)
TRACKING = "tracking"


class RunFormatError(ValueError):
    """A run directory whose files do not have the documented layout."""


# ---------------------------------------------------------------------------------------
# Pure helpers


def tracking_errors(positions: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Tracking error per drone.

    Args:
        positions: (..., N, 3) drone positions [m].
        reference: (..., N, 3) position references [m].

    Returns:
        (..., N) ``|p - r|`` [m].
    """
    return metrics.error_norm(positions, reference)


def formation_errors_at(scenario: Scenario, t: np.ndarray, positions: np.ndarray,
                        drone_ids: Sequence[int], leader: np.ndarray) -> np.ndarray:
    """Formation error of some of a scenario's drones, by the definition of
    :func:`swarm.report.formation_errors`, with the leader given at each sample (a live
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


def swarm_rms(errors: np.ndarray, alive: np.ndarray | None = None) -> np.ndarray:
    """Swarm RMS error, over the drones counted at each time.

    Args:
        errors: (..., N) errors [m]; NaN entries never count.
        alive: (..., N) bool, which drones count (the alive ones, or the alive
            followers), or None for all. Where none counts, all finite ones do.

    Returns:
        (...) ``sqrt(mean e_i^2)`` over the counted drones [m] (NaN where none is finite).
    """
    e = np.asarray(errors, dtype=np.float64)
    finite = np.isfinite(e)
    mask = finite if alive is None else np.asarray(alive, dtype=bool) & finite
    mask = np.where(mask.any(axis=-1, keepdims=True), mask, finite)
    e2 = np.where(mask, np.square(np.where(finite, e, 0.0)), 0.0)
    count = mask.sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.sqrt(np.where(count > 0, e2.sum(axis=-1) / np.maximum(count, 1), np.nan))


def quat_wxyz_from_euler(theta: np.ndarray, phi: np.ndarray, psi: np.ndarray) -> np.ndarray:
    """Quaternion of the ZYX Euler attitude ``R = Rz(psi) Ry(theta) Rx(phi)``.

    Args:
        theta: (...) pitch [rad].
        phi: (...) roll [rad].
        psi: (...) yaw [rad].

    Returns:
        (..., 4) unit quaternions ``(w, x, y, z)``, the product ``qz(psi) qy(theta) qx(phi)``.
    """
    half = 0.5 * np.asarray(np.broadcast_arrays(theta, phi, psi), dtype=np.float64)
    (ct, cf, cp), (st, sf, sp) = np.cos(half), np.sin(half)
    cpct, spst, cpst, spct = cp * ct, sp * st, cp * st, sp * ct
    return np.stack([cpct * cf + spst * sf, cpct * sf - spst * cf,
                     cpst * cf + spct * sf, spct * cf - cpst * sf], axis=-1)


def default_edges(drone_ids: Sequence[int], positions: np.ndarray | None = None
                  ) -> list[tuple[int, int]]:
    """The formation edges to draw when the manifest names none.

    A complete graph for N <= 4; otherwise a nearest-neighbour chain: start at the first
    drone and repeatedly link the nearest drone not yet in the chain.

    Args:
        drone_ids: (N,) drone ids.
        positions: (N, 3) positions [m] for the chain (None: chain in id order).

    Returns:
        Edges as pairs of drone ids.
    """
    ids = [int(i) for i in drone_ids]
    n = len(ids)
    if n <= 4:
        return [(ids[a], ids[b]) for a in range(n) for b in range(a + 1, n)]
    if positions is None:
        return list(itertools.pairwise(ids))
    pos = np.asarray(positions, dtype=np.float64)
    order = [0]
    left = set(range(1, n))
    while left:
        last = pos[order[-1]]
        nxt = min(left, key=lambda j: float(np.linalg.norm(pos[j] - last)))
        order.append(nxt)
        left.remove(nxt)
    return [(ids[a], ids[b]) for a, b in itertools.pairwise(order)]


def _wrap(angle: np.ndarray) -> np.ndarray:
    return (angle + np.pi) % (2 * np.pi) - np.pi


# ---------------------------------------------------------------------------------------
# Values


@dataclass(frozen=True)
class Frame:
    """The swarm at one instant."""

    t: float
    """Simulation time [s]."""
    drone_ids: np.ndarray
    """(N,) int drone ids; row i of every array below is drone ``drone_ids[i]``."""
    state: np.ndarray
    """(N, 12) ``[x, y, z, vx, vy, vz, theta, phi, psi, p_theta, p_phi, p_psi]``."""
    reference: np.ndarray
    """(N, 3) position references [m]."""
    rotor_speed: np.ndarray
    """(N, 4) rotor speeds [rad/s]."""
    wind: np.ndarray
    """(N, 3) air velocity at each drone [m/s] (zeros where unknown)."""
    alive: np.ndarray
    """(N,) bool."""
    leader: int
    """The leader's drone id."""

    @property
    def positions(self) -> np.ndarray:
        """(N, 3) ``[x, y, z]`` [m]."""
        return self.state[:, 0:3]

    formation: np.ndarray | None = None
    """(N,) formation error [m] (NaN: not alive, or no leader); None: unknown (no
    scenario)."""

    @property
    def tracking_errors(self) -> np.ndarray:
        """(N,) tracking error ``|p - r|`` [m]."""
        return tracking_errors(self.positions, self.reference)

    @property
    def alive_positions(self) -> np.ndarray:
        """(M, 3) the positions of the alive drones with a finite position [m] (all
        finite ones when none is alive)."""
        ok = np.isfinite(self.positions).all(axis=1)
        keep = ok & self.alive if (ok & self.alive).any() else ok
        return self.positions[keep]

    @property
    def quaternions(self) -> np.ndarray:
        """(N, 4) body attitude ``(w, x, y, z)``."""
        return quat_wxyz_from_euler(self.state[:, 6], self.state[:, 7], self.state[:, 8])

    @property
    def follower_mask(self) -> np.ndarray:
        """(N,) bool, True for every drone but the leader."""
        return self.drone_ids != self.leader


@dataclass(frozen=True)
class History:
    """A window of the recent past, on one time axis, for charts and trails."""

    t: np.ndarray
    """(K,) simulation time [s], increasing."""
    positions: np.ndarray
    """(K, N, 3) [m]."""
    formation: np.ndarray
    """(K, N) formation error [m] (NaN: not alive, no leader, or no scenario)."""
    formation_rms: np.ndarray
    """(K,) swarm RMS formation error over the alive followers [m]."""
    tracking: np.ndarray
    """(K, N) tracking error ``|p - r|`` [m]."""
    tracking_rms: np.ndarray
    """(K,) swarm RMS tracking error over the alive drones [m]."""
    rotor_speed: np.ndarray
    """(K, N, 4) [rad/s]."""

    @property
    def altitude(self) -> np.ndarray:
        """(K, N) z [m]."""
        return self.positions[:, :, 2]

    def errors(self, metric: str = FORMATION) -> tuple[np.ndarray, np.ndarray]:
        """``(K, N)`` per-drone errors and ``(K,)`` their swarm RMS [m] of one measure
        (:data:`FORMATION` or :data:`TRACKING`)."""
        if metric == FORMATION:
            return self.formation, self.formation_rms
        if metric == TRACKING:
            return self.tracking, self.tracking_rms
        raise ValueError(f"metric must be {FORMATION!r} or {TRACKING!r}, got {metric!r}")

    def since(self, t0: float) -> History:
        """The samples at or after ``t0`` [s]."""
        k = int(np.searchsorted(self.t, t0, side="left"))
        return History(*(getattr(self, f.name)[k:] for f in dataclasses.fields(self)))

    @staticmethod
    def empty(n: int) -> History:
        """A window with no samples for ``n`` drones."""
        return History(np.zeros(0), np.zeros((0, n, 3)), np.zeros((0, n)), np.zeros(0),
                       np.zeros((0, n)), np.zeros(0), np.zeros((0, n, 4)))


@dataclass(frozen=True)
class Event:
    """One line of ``events.jsonl`` (or one the live source noticed)."""

    t: float
    """Simulation time [s]."""
    kind: str
    """``start``, ``drone_lost``, ``leader_change``, ``stall``, ``stop``, ..."""
    drone_id: int | None = None
    detail: str = ""
    wall: float | None = None
    """Unix time [s]."""

    def describe(self) -> str:
        """One line for the panel, e.g. ``t=12.30 s drone_lost d2: link down``."""
        who = f" d{self.drone_id}" if self.drone_id is not None else ""
        what = f": {self.detail}" if self.detail else ""
        return f"t={self.t:.2f} s {self.kind}{who}{what}"


@dataclass
class SourceStats:
    """Message counters of a live source (all zero for a replay)."""

    received: int = 0
    """State messages accepted."""
    late: int = 0
    """Messages whose tick was older than the newest seen from that drone (ignored)."""
    duplicate: int = 0
    """Messages repeating the newest tick (resends included; ignored)."""
    dropped: int = 0
    """Ticks never seen: gaps in a drone's tick sequence, in units of its tick stride."""
    malformed: int = 0
    """Messages whose fields had the wrong shape or type (ignored)."""
    bus: dict[str, Any] = field(default_factory=dict)
    """The bus's own counters, when it offers any."""

    def describe(self) -> str:
        """One line for the panel."""
        text = (f"rx {self.received}, dropped {self.dropped}, late {self.late}, "
                f"dup {self.duplicate}, bad {self.malformed}")
        if self.bus:
            text += " | bus: " + ", ".join(f"{k} {v}" for k, v in sorted(self.bus.items()))
        return text


class WindField(Protocol):
    """The shared wind field (``swarm/wind.py``): air velocity at positions."""

    def velocity(self, t: float, positions: np.ndarray) -> np.ndarray:
        """(M, 3) air velocity [m/s] at (M, 3) positions [m] at time t [s]."""
        ...


class Source(Protocol):
    """What :class:`web.app.SwarmView` reads. Replay sources answer for any time ``t``;
    live sources ignore ``t`` and answer with the newest data."""

    live: bool
    controller: str
    name: str

    @property
    def drone_ids(self) -> np.ndarray:
        """(N,) the drones known so far."""
        ...

    @property
    def edges(self) -> list[tuple[int, int]]:
        """Formation edges to draw, as pairs of drone ids."""
        ...

    @property
    def has_wind(self) -> bool:
        """Whether :attr:`Frame.wind` carries data."""
        ...

    @property
    def wind_field(self) -> WindField | None:
        """The true wind field, when known (else the view interpolates the drones')."""
        ...

    @property
    def formation_note(self) -> str | None:
        """None when the formation error is known; else why not (one line)."""
        ...

    def frame(self, t: float | None = None) -> Frame | None:
        """The swarm at time t (replay) or now (live); None before any data."""
        ...

    def history(self, t_end: float | None, window: float, max_points: int = 200) -> History:
        """Samples in ``[t_end - window, t_end]`` [s], at most ``max_points``."""
        ...

    def events(self, t_end: float | None = None) -> list[Event]:
        """Events up to ``t_end`` (all for None), oldest first."""
        ...

    def stats(self) -> SourceStats:
        """Message counters."""
        ...


# ---------------------------------------------------------------------------------------
# Replay


def load_events(path: Path) -> list[Event]:
    """Read ``events.jsonl``; blank or malformed lines are skipped, a null ``t`` is
    estimated from ``wall``.

    Args:
        path: the file (a missing file gives no events).

    Returns:
        Events sorted by time.
    """
    if not path.exists():
        return []
    rows = []
    for line in path.read_text().splitlines():
        if not line.strip():
            continue
        try:
            obj = json.loads(line)
            drone = obj.get("drone_id")
            rows.append((
                None if obj.get("t") is None else float(obj["t"]), str(obj["kind"]),
                None if drone is None else int(drone), str(obj.get("detail") or ""),
                None if obj.get("wall") is None else float(obj["wall"]),
            ))
        except (ValueError, KeyError, TypeError, AttributeError):
            continue
    # An event logged without a simulation time gets one from its wall time, relative to
    # the first event that has both (else it counts as at the start).
    anchor = next(((t, w) for t, _, _, _, w in rows if t is not None and w is not None), None)
    events = []
    for t, kind, drone, detail, wall in rows:
        if t is None:
            t = anchor[0] + wall - anchor[1] if anchor and wall is not None else 0.0
        events.append(Event(t=t, kind=kind, drone_id=drone, detail=detail, wall=wall))
    events.sort(key=lambda e: e.t)
    return events


def _require(npz: Any, path: Path, key: str, shape: tuple[int | None, ...]) -> np.ndarray:
    if key not in npz:
        raise RunFormatError(f"{path}: missing array {key!r}")
    arr = np.asarray(npz[key])
    ok = arr.ndim == len(shape) and all(s is None or s == a for s, a in
                                        zip(shape, arr.shape, strict=True))
    if not ok:
        want = "(" + ", ".join("?" if s is None else str(s) for s in shape) + ")"
        raise RunFormatError(f"{path}: {key}: expected shape {want}, got {arr.shape}")
    return arr


class ReplaySource:
    """A recorded run, answering for any simulation time.

    States, references, rotor speeds, winds and formation errors are interpolated
    linearly between logged samples (angles along the short way round); ``alive`` is held
    from the previous sample and also cleared by ``drone_lost`` events. The formation
    error is computed once, with :func:`swarm.report.formation_errors`, from the run's
    ``scenario.toml`` (without one it is unknown: see :attr:`formation_note`).

    Args:
        run_dir: a run directory (``trajectory.npz``, optional ``manifest.json``,
            ``events.jsonl`` and ``scenario.toml``).
        wind_field: the true wind field, if the caller can rebuild it (optional).
        scenario: the run's scenario (None: read ``scenario.toml`` when there is one).

    Raises:
        RunFormatError: a missing file or an array of the wrong shape (names the file and
            the key).
    """

    live = False

    def __init__(self, run_dir: str | Path, wind_field: WindField | None = None,
                 scenario: Scenario | None = None) -> None:
        self.run_dir = Path(run_dir)
        traj_path = self.run_dir / "trajectory.npz"
        if not traj_path.exists():
            raise RunFormatError(f"{self.run_dir}: no trajectory.npz")
        with np.load(traj_path) as npz:
            self.t = _require(npz, traj_path, "t", (None,)).astype(np.float64)
            big_t = self.t.shape[0]
            self.state = _require(npz, traj_path, "state", (big_t, None, 12)).astype(np.float64)
            n = self.state.shape[1]
            self._ids = _require(npz, traj_path, "drone_ids", (n,)).astype(np.int64)
            self.reference = _require(npz, traj_path, "reference", (big_t, n, 3)).astype(float)
            self._has_wind = "wind" in npz
            self.rotor_speed = (_require(npz, traj_path, "rotor_speed", (big_t, n, 4))
                                .astype(float) if "rotor_speed" in npz
                                else np.zeros((big_t, n, 4)))
            self.wind = (_require(npz, traj_path, "wind", (big_t, n, 3)).astype(float)
                         if self._has_wind else np.zeros((big_t, n, 3)))
            self.alive = (_require(npz, traj_path, "alive", (big_t, n)).astype(bool)
                          if "alive" in npz else np.ones((big_t, n), dtype=bool))
        if big_t == 0:
            raise RunFormatError(f"{traj_path}: t: no samples")
        if np.any(np.diff(self.t) <= 0):
            raise RunFormatError(f"{traj_path}: t: not strictly increasing")
        manifest_path = self.run_dir / "manifest.json"
        self.manifest: dict[str, Any] = (json.loads(manifest_path.read_text())
                                         if manifest_path.exists() else {})
        self.controller = str(self.manifest.get("controller", "unknown"))
        self.name = str(self.manifest.get("scenario", self.run_dir.name))
        self._events = load_events(self.run_dir / "events.jsonl")
        self._wind_field = wind_field
        # Deaths announced by events (and never revived) clear `alive` from then on.
        for ev in self._events:
            if ev.kind == "drone_lost" and ev.drone_id in self._ids:
                col = int(np.flatnonzero(self._ids == ev.drone_id)[0])
                self.alive[self.t >= ev.t - 1e-9, col] = False
        pos = self.state[:, :, 0:3]
        self.tracking = tracking_errors(pos, self.reference)
        self.tracking_rms = swarm_rms(self.tracking, self.alive)
        self.scenario, self._formation_note = self._scenario(scenario)
        self.formation = np.full((big_t, n), np.nan)
        self.formation_rms = np.full(big_t, np.nan)
        if self.scenario is not None:
            self._formation_errors(self.scenario)
        leader = self.manifest.get("leader")
        self._leader0 = int(leader) if leader is not None else int(self._ids[0])
        raw_edges = self.manifest.get("edges")
        if raw_edges:  # directed (listener, talker) pairs: draw each link once
            self._edges = sorted({(min(int(a), int(b)), max(int(a), int(b)))
                                  for a, b in raw_edges if int(a) != int(b)})
        else:
            self._edges = default_edges(self._ids, self.state[0, :, 0:3])

    def _scenario(self, given: Scenario | None) -> tuple[Scenario | None, str | None]:
        """The run's scenario and None, or None and why there is none."""
        scenario = given
        if scenario is None:
            path = self.run_dir / "scenario.toml"
            if not path.exists():
                return None, "no scenario.toml in the run directory"
            try:
                scenario = load_scenario(path)
            except (OSError, ValueError) as exc:  # e.g. written by another version
                return None, f"scenario.toml unreadable: {exc}"
        if sorted(scenario.drone_ids) != sorted(self._ids.tolist()):
            return None, "scenario.toml names other drones than trajectory.npz"
        return scenario, None

    def _formation_errors(self, scenario: Scenario) -> None:
        """Fill ``formation`` (T, N) and ``formation_rms`` (T,) in the run's drone order."""
        order = [list(self._ids).index(d) for d in scenario.drone_ids]  # scenario -> run
        pos = self.state[:, order, 0:3]
        alive = self.alive[:, order]
        err = swarm_report.formation_errors(scenario, self.t, pos, alive)
        lead = swarm_report.leaders(scenario, alive)
        followers = alive & (np.arange(len(order))[None, :] != lead[:, None])
        self.formation[:, order] = err
        self.formation_rms = swarm_rms(err, followers)
        # no leader, or no follower left: the formation has no error to show
        self.formation_rms[(lead < 0) | ~followers.any(axis=1)] = np.nan

    # -- the Source interface

    @property
    def drone_ids(self) -> np.ndarray:
        return self._ids

    @property
    def edges(self) -> list[tuple[int, int]]:
        return self._edges

    @property
    def has_wind(self) -> bool:
        return self._has_wind

    @property
    def wind_field(self) -> WindField | None:
        return self._wind_field

    @property
    def formation_note(self) -> str | None:
        return self._formation_note

    @property
    def t_start(self) -> float:
        """First logged time [s]."""
        return float(self.t[0])

    @property
    def t_end(self) -> float:
        """Last logged time [s]."""
        return float(self.t[-1])

    @property
    def duration(self) -> float:
        """``t_end - t_start`` [s]."""
        return self.t_end - self.t_start

    def leader_at(self, t: float) -> int:
        """The manifest's leader, changed by ``leader_change`` events up to ``t``."""
        leader = self._leader0
        for ev in self._events:
            if ev.t > t:
                break
            if ev.kind == "leader_change" and ev.drone_id is not None:
                leader = ev.drone_id
        return leader

    def frame(self, t: float | None = None) -> Frame:
        """The swarm at time t [s] (clamped to the log; None: the end)."""
        t = self.t_end if t is None else min(max(float(t), self.t_start), self.t_end)
        k = int(np.searchsorted(self.t, t, side="right")) - 1
        k = min(max(k, 0), len(self.t) - 1)
        if k + 1 < len(self.t):
            w = (t - self.t[k]) / (self.t[k + 1] - self.t[k])
        else:
            w = 0.0
        if w <= 0.0:
            state, ref = self.state[k].copy(), self.reference[k].copy()
            rotor, wind = self.rotor_speed[k].copy(), self.wind[k].copy()
        else:
            def lerp(a: np.ndarray) -> np.ndarray:
                return a[k] + w * (a[k + 1] - a[k])

            state = lerp(self.state)
            d_ang = _wrap(self.state[k + 1, :, 6:9] - self.state[k, :, 6:9])
            state[:, 6:9] = self.state[k, :, 6:9] + w * d_ang
            ref, rotor, wind = lerp(self.reference), lerp(self.rotor_speed), lerp(self.wind)
        form = (self.formation[k].copy() if w <= 0.0
                else self.formation[k] + w * (self.formation[k + 1] - self.formation[k]))
        return Frame(t=t, drone_ids=self._ids, state=state, reference=ref, rotor_speed=rotor,
                     wind=wind, alive=self.alive[k].copy(), leader=self.leader_at(t),
                     formation=None if self.scenario is None else form)

    def frame_at(self, t: float) -> Frame:
        """The swarm at time t [s] (clamped to the log); the same as :meth:`frame`."""
        return self.frame(t)

    def history(self, t_end: float | None, window: float, max_points: int = 200) -> History:
        t_end = self.t_end if t_end is None else float(t_end)
        lo = int(np.searchsorted(self.t, t_end - window, side="left"))
        hi = int(np.searchsorted(self.t, t_end, side="right"))
        if hi <= lo:
            return History.empty(len(self._ids))
        step = max(1, math.ceil((hi - lo) / max_points))
        idx = np.arange(hi - 1, lo - 1, -step)[::-1]  # always keeps the newest sample
        return History(t=self.t[idx], positions=self.state[idx, :, 0:3],
                       formation=self.formation[idx], formation_rms=self.formation_rms[idx],
                       tracking=self.tracking[idx], tracking_rms=self.tracking_rms[idx],
                       rotor_speed=self.rotor_speed[idx])

    def path(self, drone_id: int, t_end: float | None, max_points: int = 400) -> np.ndarray:
        """(K, 3) the whole path of one drone from the start up to ``t_end`` [m]."""
        t_end = self.t_end if t_end is None else float(t_end)
        hi = int(np.searchsorted(self.t, t_end, side="right"))
        col = int(np.flatnonzero(self._ids == drone_id)[0])
        step = max(1, math.ceil(hi / max_points))
        idx = np.arange(hi - 1, -1, -step)[::-1]
        return self.state[idx, col, 0:3]

    def events(self, t_end: float | None = None) -> list[Event]:
        if t_end is None:
            return list(self._events)
        return [e for e in self._events if e.t <= t_end]

    def stats(self) -> SourceStats:
        return SourceStats()


def is_compare_dir(path: str | Path) -> bool:
    """Whether ``path`` is a compare run directory: ``compare.json`` and no run of its
    own, or at least two controllers' sub-runs."""
    p = Path(path)
    subs = sum((p / c / "trajectory.npz").exists() for c in COMPARE_CONTROLLERS)
    return subs >= 2 or ((p / "compare.json").exists() and not (p / "trajectory.npz").exists())


class CompareSource:
    """The runs of a compare run directory (``swarm compare --out DIR``), on one clock:
    one per controller of ``swarm.compare.CONTROLLERS`` whose sub-directory exists, in
    that order.

    Args:
        compare_dir: holds ``<controller>/`` run directories and ``compare.json``.

    Raises:
        RunFormatError: no sub-run, or a malformed one.
    """

    def __init__(self, compare_dir: str | Path) -> None:
        self.compare_dir = Path(compare_dir)
        meta_path = self.compare_dir / "compare.json"
        self.meta: dict[str, Any] = (json.loads(meta_path.read_text())
                                     if meta_path.exists() else {})
        self.runs: dict[str, ReplaySource] = {
            name: ReplaySource(self.compare_dir / name) for name in COMPARE_CONTROLLERS
            if (self.compare_dir / name).is_dir()}
        if not self.runs:
            raise RunFormatError(f"{self.compare_dir}: none of the run directories "
                                 f"{', '.join(n + '/' for n in COMPARE_CONTROLLERS)}")

    @property
    def sources(self) -> list[ReplaySource]:
        """The runs in display order."""
        return list(self.runs.values())

    @property
    def t_start(self) -> float:
        return min(s.t_start for s in self.sources)

    @property
    def t_end(self) -> float:
        return max(s.t_end for s in self.sources)

    @property
    def duration(self) -> float:
        return self.t_end - self.t_start


def load_source(run_dir: str | Path) -> ReplaySource | CompareSource:
    """A :class:`CompareSource` for a compare directory, else a :class:`ReplaySource`."""
    return CompareSource(run_dir) if is_compare_dir(run_dir) else ReplaySource(run_dir)


# ---------------------------------------------------------------------------------------
# Live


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


def _interp_rows(ts: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Rows (K, W) whose column 0 is increasing time, interpolated linearly at ts (M,),
    held flat outside; returns (M, W)."""
    t = rows[:, 0]
    if len(t) == 1:
        return np.repeat(rows, len(ts), axis=0)
    j = np.clip(np.searchsorted(t, ts, side="right"), 1, len(t) - 1)
    t0, t1 = t[j - 1], t[j]
    w = np.clip((ts - t0) / np.where(t1 > t0, t1 - t0, 1.0), 0.0, 1.0)[:, None]
    return rows[j - 1] * (1 - w) + rows[j] * w


def _vector(value: Any, n: int) -> np.ndarray:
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
        edges: formation edges (None: :func:`default_edges`).
        controller: a name for the panel.
        wind_field: the shared wind field, to show wind arrows (None: no wind shown).
        leader: the leader until a message carries the ``LEADER`` flag (None: the
            scenario's, else the lowest id).
        scenario: the run's scenario, for the formation error (None: only the tracking
            error is known).
        history_s: how much history to keep [s].
        history_dt: the finest history spacing kept [s].
        clock: wall clock [s] (for tests).
    """

    live = True

    def __init__(self, bus: Any, drone_ids: Iterable[int] | None = None, *,
                 edges: Sequence[tuple[int, int]] | None = None, controller: str = "live",
                 wind_field: WindField | None = None, leader: int | None = None,
                 scenario: Scenario | None = None, history_s: float = 60.0,
                 history_dt: float = 0.02,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if history_s <= 0 or history_dt <= 0:
            raise ValueError(f"history_s and history_dt must be > 0, got {history_s}, "
                             f"{history_dt}")
        self.bus = bus
        self.controller = controller
        self.name = str(getattr(bus, "run_id", "live"))
        self.frame_points: np.ndarray | None = None  # (K, 3) the planned path, if known
        self._wanted = None if drone_ids is None else {int(i) for i in drone_ids}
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
        bus.subscribe_states(self._on_state)
        bus.watch_alive(self._on_alive)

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
            self._version += 1
            track.tick = tick
            track.msg = (t, state, ref, rotor, flags)
            track.wall = self._clock()
            self._t_latest = max(self._t_latest, t)
            if flags & FLAG_CRASHED and track.alive:
                track.alive = False
                self._events.append(Event(t, "drone_lost", drone, "crashed flag"))
            if flags & FLAG_LEADER and self._leader != drone:
                if self._leader is not None:
                    self._events.append(Event(t, "leader_change", drone, "leader flag"))
                self._leader = drone
                self._leader_changes.append((t, drone))
            if t >= track.last_hist_t + self._history_dt * 0.999 or t < track.last_hist_t:
                row = np.empty(_H_WIDTH)
                row[_H_T] = t
                row[_H_POS] = state[0:3]
                row[_H_ERR] = float(np.linalg.norm(state[0:3] - ref))  # tracking error
                row[_H_ROT] = rotor
                track.ring.append(row)
                track.last_hist_t = t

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
        followers = alive & (np.asarray(ids)[None, :] != leaders[:, None])
        rms = swarm_rms(err, followers)
        rms[~followers.any(axis=1)] = np.nan
        return err, rms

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
        formation = None
        if self.scenario is not None:
            formation = self._formation(np.array([t_now]), state[None, :, 0:3], ids,
                                        alive[None], np.array([leader]))[0][0]
        frame = Frame(t=t_now, drone_ids=np.array(ids, dtype=np.int64), state=state,
                      reference=np.stack([r[2] for r in rows]),
                      rotor_speed=np.stack([r[3] for r in rows]), wind=wind, alive=alive,
                      leader=leader, formation=formation)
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

    def seconds_since_last_message(self) -> float | None:
        """Wall time since the newest message of any drone [s] (None before any)."""
        with self._lock:
            walls = [tr.wall for tr in self._tracks.values() if tr.msg is not None]
        return None if not walls else self._clock() - max(walls)
