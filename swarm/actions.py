"""What a person does to a live run, as data: lose a drone, throw a gust, change the
formation's shape (the cockpit's actions; steering has its own stream,
:mod:`swarm.setpoints`).

An :class:`Action` takes effect at an exchange tick. It is the scenario's own kind of
event moved in time, so :func:`amend` folds actions into a scenario: a loss is a
``[[loss]]``, a gust a ``[[wind.gusts]]`` that starts at its point and tick
(``from_origin``: it blew nowhere before), a shape a ``[[formation.change]]``. A run that
took actions live and the amended scenario flown from the start are the same run; that
is how ``swarm run --events`` and ``swarm launch --events`` replay a session.

A run logs each action in ``events.jsonl`` as an event of kind ``"action"``
(:func:`as_event`); :func:`read` takes them back out of such a file.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any, Literal, cast

import numpy as np

from swarm.model.wind.gusts import GustConfig
from swarm.scenario import Loss, Scenario, ShapeChange
from swarm.setpoints import json_lines

ActionKind = Literal["lose", "gust", "shape"]
KINDS: tuple[ActionKind, ...] = ("lose", "gust", "shape")
EVENT_KIND = "action"
"""The ``kind`` of an action's line in ``events.jsonl``."""

NAMED_SHAPES = ("line", "column", "v", "triangle")
"""The shapes :func:`named_shape` lays out from any number of drones."""


@dataclasses.dataclass(frozen=True)
class Action:
    """One action, at exchange tick ``tick`` (step ``tick * comm_every``).

    ``lose``: ``drone_id`` stops there and the others drop it, as a ``[[loss]]``.
    ``gust``: ``gust`` (its ``start_s`` the tick's time, ``from_origin``) blows from
    there. ``shape``: ``change`` (its ``t_s`` the tick's time) begins there.
    """

    tick: int
    kind: ActionKind
    drone_id: int | None = None
    gust: GustConfig | None = None
    change: ShapeChange | None = None

    def as_json(self) -> dict[str, Any]:
        """The action as one JSON object (what :func:`from_json` reads)."""
        out: dict[str, Any] = {"tick": self.tick, "action": self.kind}
        if self.kind == "lose":
            out["drone_id"] = self.drone_id
        elif self.kind == "gust":
            g = cast(GustConfig, self.gust)
            out |= {"origin_m": list(g.origin_m), "heading_deg": g.heading_deg,
                    "amplitude_mps": g.amplitude_mps, "direction": list(g.direction),
                    "half_length_m": g.half_length_m}
            if g.speed_mps is not None:
                out["speed_mps"] = g.speed_mps
        else:
            c = cast(ShapeChange, self.change)
            out |= {"duration_s": c.duration_s, "offsets": [list(o) for o in c.offsets_m]}
        return out

    def describe(self) -> str:
        """One line for people: what it does."""
        if self.kind == "lose":
            return f"drone {self.drone_id} lost"
        if self.kind == "gust":
            g = cast(GustConfig, self.gust)
            x, y, z = g.origin_m
            return (f"a {g.amplitude_mps:g} m/s gust from ({x:.1f}, {y:.1f}, {z:.1f}), "
                    f"heading {g.heading_deg:g} deg")
        return f"a new shape over {cast(ShapeChange, self.change).duration_s:g} s"



def lose(tick: int, drone_id: int) -> Action:
    return Action(_tick(tick), "lose", drone_id=int(drone_id))


def gust(scenario: Scenario, tick: int, origin_m: Sequence[float] | np.ndarray,
         heading_deg: float,
         amplitude_mps: float, direction: Sequence[float] | None = None,
         half_length_m: float = 5.0, speed_mps: float | None = None) -> Action:
    """A 1-cosine gust front that starts at ``origin_m`` at ``tick`` and travels toward
    ``heading_deg``; it blows along ``direction`` (default: the way it travels)."""
    h = math.radians(heading_deg)
    way = (math.cos(h), math.sin(h), 0.0) if direction is None else direction
    ox, oy, oz = (float(v) for v in origin_m)
    dx, dy, dz = (float(v) for v in way)
    g = GustConfig(start_s=_time(scenario, _tick(tick)), origin_m=(ox, oy, oz),
                   heading_deg=float(heading_deg), speed_mps=speed_mps, amplitude_mps=amplitude_mps,
                   direction=(dx, dy, dz), half_length_m=half_length_m, from_origin=True)
    return Action(tick, "gust", gust=g)


def shape(scenario: Scenario, tick: int, offsets_m: Sequence[Sequence[float]] | np.ndarray,
          duration_s: float) -> Action:
    """The formation blends to ``offsets_m`` (one per drone, in the scenario's order)
    over ``duration_s`` from ``tick``; the graph and the frame stay."""
    offsets = tuple((float(x), float(y), float(z)) for x, y, z in offsets_m)
    return Action(_tick(tick), "shape", change=ShapeChange(
        t_s=_time(scenario, tick), duration_s=duration_s, offsets_m=offsets))


def named_shape(name: str, n: int, leader: int, spacing_m: float,
                anchor: Sequence[float] | np.ndarray = (0.0, 0.0, 0.0)) -> np.ndarray:
    """Offsets ``(n, 3)`` [m] of one of :data:`NAMED_SHAPES` for ``n`` drones, the
    ``leader``-th at ``anchor`` (its offset now) and the others behind it (-x) in their
    order, ``spacing_m`` apart: ``line`` abreast (along y), ``column`` one behind the
    other, ``v`` two wings at 45 degrees, ``triangle`` rows of 1, 2, 3, ... drones."""
    if name not in NAMED_SHAPES:
        raise ValueError(f"shape: expected one of {list(NAMED_SHAPES)}, got {name!r}")
    rel = np.zeros((n, 3))
    for k in range(1, n):  # the k-th follower
        if name == "line":
            rel[k] = (0.0, (k + 1) // 2 * (1 if k % 2 else -1), 0.0)
        elif name == "column":
            rel[k] = (-k, 0.0, 0.0)
        elif name == "v":
            back = (k + 1) // 2 * math.sqrt(0.5)  # (spacing_m along each wing)
            rel[k] = (-back, back * (1 if k % 2 else -1), 0.0)
        else:
            row = int((math.isqrt(8 * k + 1) - 1) // 2)  # rows 0, 1, 1, 2, 2, 2, ...
            seat = k - row * (row + 1) // 2
            rel[k] = (-row * math.sqrt(3) / 2, seat - row / 2, 0.0)
    order = [leader, *(i for i in range(n) if i != leader)]
    out = np.empty((n, 3))
    out[order] = rel * spacing_m + np.asarray(anchor, dtype=np.float64)
    return out


def from_json(obj: object, scenario: Scenario, where: str = "action") -> Action:
    """The action in ``obj`` (:meth:`Action.as_json`'s form; an event line's keys
    besides those are left alone).

    Raises:
        ValueError: naming ``where`` and the key.
    """
    if not isinstance(obj, dict):
        raise ValueError(f"{where}: expected an object, got {type(obj).__name__}")
    kind = obj.get("action")
    if kind not in KINDS:
        raise ValueError(f"{where}: action: expected one of {list(KINDS)}, got {kind!r}")
    need = {"lose": ("tick", "drone_id"),
            "gust": ("tick", "origin_m", "heading_deg", "amplitude_mps"),
            "shape": ("tick", "duration_s", "offsets")}[kind]
    for key in need:
        if key not in obj:
            raise ValueError(f"{where}: {key}: missing")
    try:
        tick = _whole(obj["tick"], "tick")
        if kind == "lose":
            return lose(tick, _whole(obj["drone_id"], "drone_id"))
        if kind == "gust":
            return gust(scenario, tick, _numbers(obj["origin_m"], "origin_m", 3),
                        _number(obj["heading_deg"], "heading_deg"),
                        _number(obj["amplitude_mps"], "amplitude_mps"),
                        None if obj.get("direction") is None
                        else _numbers(obj["direction"], "direction", 3),
                        _number(obj.get("half_length_m", 5.0), "half_length_m"),
                        None if obj.get("speed_mps") is None
                        else _number(obj["speed_mps"], "speed_mps"))
        offsets = obj["offsets"]
        if not isinstance(offsets, list):
            raise ValueError(f"offsets: expected a list of [x, y, z], got {offsets!r}")
        rows = [_numbers(o, f"offsets[{k}]", 3) for k, o in enumerate(offsets)]
        return shape(scenario, tick, rows, _number(obj["duration_s"], "duration_s"))
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None


def amend(scenario: Scenario, actions: Iterable[Action]) -> Scenario:
    """``scenario`` with ``actions`` folded in: losses, gusts and shape changes (after the
    scenario's own at the same time, in the order given). An action the scenario holds
    already (the same loss, gust or change) is not added again, so folding is
    idempotent: a run's ``scenario.toml``, the scenario as flown, and its
    ``events.jsonl`` may be given together.

    Raises:
        ValueError: ``action at tick K (kind): ...`` where the amended scenario is not
            valid (a drone lost twice, offsets for the wrong number of drones, a tick
            past the end).
    """
    s = scenario
    for a in actions:
        try:
            if a.tick * s.comm_every >= s.steps:
                raise ValueError(f"tick {a.tick} is past the run's end "
                                 f"({s.steps // s.comm_every} exchanges)")
            if a.kind == "lose":
                loss = Loss(t_s=_time(s, a.tick), drone=cast(int, a.drone_id))
                if loss not in s.losses:
                    s = dataclasses.replace(s, losses=(*s.losses, loss))
            elif a.kind == "gust":
                if a.gust not in s.wind.gusts:
                    s = dataclasses.replace(s, wind=dataclasses.replace(
                        s.wind, gusts=(*s.wind.gusts, cast(GustConfig, a.gust))))
            elif a.change not in s.formation.changes:
                c = cast(ShapeChange, a.change)
                ch = s.formation.changes
                at = sum(1 for x in ch if x.t_s <= c.t_s)
                s = dataclasses.replace(s, formation=dataclasses.replace(
                    s.formation, changes=(*ch[:at], c, *ch[at:])))
        except ValueError as exc:
            raise ValueError(f"action at tick {a.tick} ({a.kind}): {exc}") from None
    return s


def as_event(scenario: Scenario, action: Action, source: str) -> dict[str, Any]:
    """The ``events.jsonl`` line of an action: kind ``"action"``, its time and what it
    does, and where it came from (``source``: the browser, a file)."""
    return {"kind": EVENT_KIND, "t": _time(scenario, action.tick),
            "detail": f"{action.describe()} ({source})", **action.as_json()}


def read(path: str | Path, scenario: Scenario) -> list[Action]:
    """The actions of an ``events.jsonl`` (a run's: its other events are skipped), in
    tick order (ties in the file's order).

    Raises:
        ValueError: naming the file, the line and the key.
    """
    out = [from_json(row, scenario, where) for where, row in json_lines(path)
           if isinstance(row, dict) and row.get("kind") == EVENT_KIND]
    return sorted(out, key=lambda a: a.tick)


def _time(scenario: Scenario, tick: int) -> float:
    """The time of exchange tick ``tick`` [s] (which :func:`swarm.formation.shapes.
    event_step` takes back to that tick exactly)."""
    return tick * scenario.comm_every * scenario.dt_s


def _tick(tick: int) -> int:
    return _whole(tick, "tick")


def _whole(x: object, key: str) -> int:
    if not isinstance(x, int | np.integer) or isinstance(x, bool) or x < 0:
        raise ValueError(f"{key}: expected a whole number >= 0, got {x!r}")
    return int(x)


def _number(x: object, key: str) -> float:
    if not isinstance(x, int | float) or isinstance(x, bool) or not math.isfinite(x):
        raise ValueError(f"{key}: expected a finite number, got {x!r}")
    return float(x)


def _numbers(xs: object, key: str, n: int) -> tuple[float, ...]:
    if not isinstance(xs, list | tuple) or len(xs) != n:
        raise ValueError(f"{key}: expected {n} numbers, got {xs!r}")
    return tuple(_number(x, key) for x in xs)
