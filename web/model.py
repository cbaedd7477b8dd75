"""What the web view shows, as plain values: frames, chart windows, events and message
counters, and the :class:`Source` interface that replay and live sources implement
(:mod:`web.replay`, :mod:`web.live`).

Conventions (those of the run directory): inertial frame, z up, metres; per-drone state
``[x, y, z, vx, vy, vz, theta, phi, psi, p_theta, p_phi, p_psi]`` with theta pitch,
phi roll, psi yaw [rad] and body attitude ``R = Rz(psi) Ry(theta) Rx(phi)`` (ZYX Euler).

Two error measures, as ``metrics.json`` and ``compare.json`` define them (the definitions
live in ``swarm``; the sources import them rather than restating them):

* formation error (the default): the distance of drone i from its slot relative to the
  *current* leader's *actual* position, ``|p_i - (p_L + o_i - o_L)|`` with ``o`` the
  scenario's offsets as they stand in the world (turning with the path when
  ``formation.frame = "path"``, :func:`swarm.formation.slots.world_offsets`); zero for the
  leader, NaN for a drone not alive or while there is no leader
  (:func:`swarm.analysis.report.formation_errors`).
  Its swarm RMS is over the alive followers, as in ``compare.json``. It needs the
  scenario: a run directory's ``scenario.toml``, or the scenario given to the live source.
* tracking error: ``|p_i - r_i|`` (:func:`swarm.analysis.metrics.error_norm`), each drone against
  its own position reference; its swarm RMS is over the alive drones.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from swarm.analysis.metrics import error_norm
from web.geometry import quat_wxyz_from_euler

__all__ = [
    "FORMATION",
    "TRACKING",
    "Event",
    "Frame",
    "History",
    "Source",
    "SourceStats",
    "WindField",
    "follower_rms",
    "swarm_rms",
]

FORMATION = "formation"  # the error measures a source offers (see above)
TRACKING = "tracking"


def swarm_rms(errors: np.ndarray, alive: np.ndarray | None = None) -> np.ndarray:
    """Swarm RMS error at each time, over the drones counted then: the charts' RMS curve.

    ``swarm.analysis.metrics.swarm_rms`` is the unmasked form (every drone, NaN propagating); a
    chart needs to leave out the dead, the leader and the unknown sample by sample.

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


def follower_rms(errors: np.ndarray, alive: np.ndarray, leader: np.ndarray) -> np.ndarray:
    """The swarm RMS formation error at each time, over the alive followers.

    Args:
        errors: (K, N) formation errors [m].
        alive: (K, N) bool.
        leader: (K,) the leader's column at each time, -1 while there is none.

    Returns:
        (K,) [m]; NaN with no leader or no alive follower (no formation error to show).
    """
    lead = np.asarray(leader, dtype=np.int64)
    followers = alive & (np.arange(errors.shape[1])[None, :] != lead[:, None])
    rms = swarm_rms(errors, followers)
    rms[(lead < 0) | ~followers.any(axis=1)] = np.nan
    return rms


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
        return error_norm(self.positions, self.reference)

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
    """The shared wind field (``swarm.model.wind``): air velocity at positions."""

    def velocity(self, t: float, positions: np.ndarray) -> np.ndarray:
        """(M, 3) air velocity [m/s] at (M, 3) positions [m] at time t [s]."""
        ...


class Source(Protocol):
    """What :class:`web.view.SwarmView` reads. Replay sources answer for any time ``t``;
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
