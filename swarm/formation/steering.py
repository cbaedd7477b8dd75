"""Steering: a pilot's setpoints for the leader (or another steerable drone) during a run.

A setpoint is a world position [m] to go to or a world velocity [m/s] to fly at. It
takes effect at an exchange tick ``k`` (the tick it is stamped with) and stays in force
until the next one for that drone. From its first setpoint on, a steered drone no longer
flies its slot of the plan: it flies a *steered point* ``(p, v)`` that starts where its
reference was at that tick and moves, one exchange period ``tau`` at a time, at a
constant acceleration ``a`` chosen for the period (:func:`acceleration`)::

    velocity setpoint w:  v_d = w, shortened to max_speed
    position setpoint q:  e = q - p;  v_d = e / |e| min(max_speed, sqrt(2 a_max |e|), |e| / tau)
    a = (v_d - v) / tau, shortened to a_max;   p += v tau + a tau^2 / 2;  v += a tau

(``max_speed`` and ``a_max`` are ``leader.max_speed_mps`` and ``leader.max_accel_mps2``;
the square root brakes so as to stop at ``q``). Its reference over the period is that
constant-acceleration arc (:data:`swarm.formation.references.REF_FREE`), so ``r``, ``r'`` and
``r''`` agree with each other. The followers are never told: under consensus they follow
the drone where it is.

Every engine applies the same setpoints at the same ticks with the same arithmetic, so
a lock-step launch steered live equals ``swarm run --steer`` of its log
(``steering.jsonl``: one JSON object a setpoint, :mod:`swarm.setpoints`). Setpoints are never
trusted: :func:`check` refuses or clamps them, and :class:`SteerStats` counts why.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, fields

import numpy as np

from swarm.scenario import POSITION_M, Scenario
from swarm.setpoints import Setpoint, SetpointKind, read


@dataclass
class SteerStats:
    """What became of the setpoints a drone (or a run) was sent."""

    accepted: int = 0
    """Taken as they came."""
    clamped: int = 0
    """Accepted, their velocity shortened to ``leader.max_speed_mps``."""
    superseded: int = 0
    """Accepted, then replaced by a later one before their tick (the last one counts)."""
    unknown_drone: int = 0
    """Refused: no such drone in the scenario."""
    not_steerable: int = 0
    """Refused: the drone is neither the leader nor in ``leader.steerable``."""
    out_of_range: int = 0
    """Refused: a position beyond the scenario's coordinate limit, or a non-finite value."""

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


def check(s: Scenario, drone_id: int, kind: SetpointKind, value: Iterable[float],
          stats: SteerStats) -> tuple[float, float, float] | None:
    """The setpoint as ``s`` allows it (a velocity clamped to the speed limit), or None if
    refused; ``stats`` counts which."""
    if drone_id not in s.drone_ids:
        stats.unknown_drone += 1
        return None
    if drone_id not in s.steerable_ids:
        stats.not_steerable += 1
        return None
    v = tuple(float(x) for x in value)
    if len(v) != 3 or not all(math.isfinite(x) for x in v) or (
            kind == SetpointKind.POSITION and max(abs(x) for x in v) > POSITION_M):
        stats.out_of_range += 1
        return None
    stats.accepted += 1
    if kind == SetpointKind.VELOCITY:
        speed = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
        if speed > s.leader.max_speed_mps:
            stats.clamped += 1
            k = s.leader.max_speed_mps / speed
            v = (v[0] * k, v[1] * k, v[2] * k)
    return (v[0], v[1], v[2])


def _shorten(x: np.ndarray, limit: float) -> np.ndarray:
    n = float(np.sqrt(x @ x))
    return x * (limit / n) if n > limit else x


def acceleration(p: np.ndarray, v: np.ndarray, kind: SetpointKind, value: np.ndarray,
                 tau: float, max_speed: float, max_accel: float) -> np.ndarray:
    """The steered point's acceleration ``(3,)`` [m/s^2] over the next period ``tau`` [s]
    from ``p, v (3,)`` toward the setpoint (see the module docstring)."""
    if kind == SetpointKind.VELOCITY:
        want = _shorten(value, max_speed)
    else:
        e = value - p
        dist = float(np.sqrt(e @ e))
        speed = min(max_speed, math.sqrt(2.0 * max_accel * dist), dist / tau)
        want = e * (speed / dist) if dist > 0.0 else np.zeros(3)
    return _shorten((want - v) / tau, max_accel)


class Steering:
    """The setpoints of one scenario's run and the point each steered drone follows.

    Setpoints come scheduled (a replayed log: :meth:`schedule`) or as they arrive (a live
    run: :meth:`take` at the tick they take effect); :meth:`base` gives a steered drone's
    reference over each exchange period and moves its point on. ``applied`` is the log.
    """

    def __init__(self, scenario: Scenario, setpoints: Iterable[Setpoint] = ()) -> None:
        self.s = scenario
        self.tau = scenario.comm_every * scenario.dt_s  # [s]
        self.stats = SteerStats()
        self._due: dict[tuple[int, int], Setpoint] = {}  # (tick, index): the last one
        self._now: dict[int, Setpoint] = {}  # by drone index: the setpoint in force
        self._point: dict[int, np.ndarray] = {}  # by drone index: [p (3), v (3)]
        self.applied: list[Setpoint] = []
        self.schedule(setpoints)

    def schedule(self, setpoints: Iterable[Setpoint]) -> None:
        """Add setpoints to apply at their ticks (checked as :func:`check` does)."""
        for sp in setpoints:
            value = check(self.s, sp.drone_id, sp.kind, sp.value, self.stats)
            if value is None:
                continue
            key = (sp.tick, self.s.drone_ids.index(sp.drone_id))
            if key in self._due:
                self.stats.superseded += 1
            self._due[key] = sp._replace(value=value)

    def take(self, tick: int, drone_id: int, kind: SetpointKind,
             value: Iterable[float]) -> None:
        """A setpoint that arrived now, to take effect at ``tick``."""
        x, y, z = (float(v) for v in value)
        self.schedule([Setpoint(tick, drone_id, SetpointKind(kind), (x, y, z))])

    def steered(self, index: int, step: int) -> bool:
        """Whether drone ``index`` flies a steered point from tick ``step`` on (a setpoint
        is in force or takes effect then): :meth:`base` gives it."""
        return index in self._now or (step // self.s.comm_every, index) in self._due

    def base(self, index: int, step: int, reference: np.ndarray) -> np.ndarray | None:
        """Drone ``index``'s steered reference from tick ``step`` (a multiple of
        ``comm_every``) over one exchange period: ``[p, v, a] (9,)``, or None while it is
        not steered. ``reference (6,)``: its position and velocity on the plan now, where
        its point starts at its first setpoint."""
        tick = step // self.s.comm_every
        due = self._due.pop((tick, index), None)
        if due is not None:
            self._now[index] = due
            self.applied.append(due)
        sp = self._now.get(index)
        if sp is None:
            return None
        point = self._point.setdefault(index, np.array(reference[0:6], dtype=np.float64))
        p, v = point[0:3], point[3:6]
        lim = self.s.leader
        a = acceleration(p, v, sp.kind, np.asarray(sp.value), self.tau, lim.max_speed_mps,
                         lim.max_accel_mps2)
        out = np.concatenate([p, v, a])
        tau = self.tau
        point[0:3] = p + v * tau + 0.5 * a * (tau * tau)
        point[3:6] = v + a * tau
        return out


def recorded(scenario: Scenario) -> list[Setpoint]:
    """The setpoints of the scenario's own steering (``leader.steering``), none without."""
    if not scenario.leader.steering:
        return []
    return read(scenario.leader.steering, scenario.steerable_ids)
