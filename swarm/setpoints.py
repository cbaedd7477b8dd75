"""A pilot's setpoints as data: what a setpoint is (:class:`Setpoint`, its
:class:`SetpointKind`) and the ``steering.jsonl`` file that holds them, one JSON object a
line (:func:`read`, :func:`write`).

A run logs the setpoints it applied in this format, ``swarm run --steer`` replays one, and
a scenario's ``leader.steering`` names one. How a drone flies them is
:mod:`swarm.formation.steering`; how they travel between processes,
:class:`swarm.link.messages.SteerMessage`.
"""

from __future__ import annotations

import enum
import json
import math
from collections.abc import Collection, Iterable, Iterator
from pathlib import Path
from typing import NamedTuple


class SetpointKind(enum.IntEnum):
    """What a setpoint is (u8 on the wire)."""

    POSITION = 1
    """Go to this world position [m], within the scenario's speed and acceleration."""
    VELOCITY = 2
    """Fly at this world velocity [m/s] (clamped to the scenario's speed limit)."""


KINDS = {"position": SetpointKind.POSITION, "velocity": SetpointKind.VELOCITY}
NAMES = {v: k for k, v in KINDS.items()}


class Setpoint(NamedTuple):
    """One accepted setpoint, as logged and replayed."""

    tick: int  # the exchange tick it takes effect at (step = tick * comm_every)
    drone_id: int
    kind: SetpointKind
    value: tuple[float, float, float]  # position [m] or velocity [m/s], world frame

    def as_json(self, **extra: object) -> dict:
        return {"tick": self.tick, "drone_id": self.drone_id, "kind": NAMES[self.kind],
                "value": list(self.value), **extra}


def json_lines(path: str | Path) -> Iterator[tuple[str, object]]:
    """The JSON value of each non-blank line of a JSON-lines file, with where it is
    (``FILE:LINE``, for the caller's errors): ``steering.jsonl``, ``events.jsonl``.

    Raises:
        ValueError: the file cannot be read, or a line is not JSON (naming it).
    """
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except OSError as exc:
        raise ValueError(f"{path}: cannot read: {exc.strerror or exc}") from None
    for n, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            value = json.loads(line)
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}:{n}: not JSON: {exc.msg}") from None
        yield f"{path}:{n}", value


def read(path: str | Path, steerable: Collection[int] | None = None) -> list[Setpoint]:
    """The setpoints of a ``steering.jsonl`` file (the log of a run, or one written by
    hand): each line ``{"tick", "drone_id", "kind": "position"|"velocity", "value": [x,
    y, z]}`` (more keys are kept out). With ``steerable``, every drone must be among them.

    Raises:
        ValueError: naming the file, the line and the key.
    """
    out = []
    for where, row in json_lines(path):
        if not isinstance(row, dict):
            raise ValueError(f"{where}: expected an object, got {type(row).__name__}")
        for key in ("tick", "drone_id", "kind", "value"):
            if key not in row:
                raise ValueError(f"{where}: {key}: missing")
        tick, drone, kind, value = row["tick"], row["drone_id"], row["kind"], row["value"]
        for key, x in (("tick", tick), ("drone_id", drone)):
            if not isinstance(x, int) or isinstance(x, bool) or x < 0:
                raise ValueError(f"{where}: {key}: expected a whole number >= 0, got {x!r}")
        if kind not in KINDS:
            raise ValueError(f"{where}: kind: expected one of {sorted(KINDS)}, got {kind!r}")
        if (not isinstance(value, list) or len(value) != 3 or not all(
                isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)
                for x in value)):
            raise ValueError(f"{where}: value: expected 3 finite numbers, got {value!r}")
        if steerable is not None and drone not in steerable:
            raise ValueError(f"{where}: drone_id: {drone} is not steerable "
                             f"(steerable: {list(steerable)})")
        x, y, z = (float(v) for v in value)
        out.append(Setpoint(tick, drone, KINDS[kind], (x, y, z)))
    return out


def write(path: Path, setpoints: Iterable[Setpoint]) -> None:
    """Write setpoints as :func:`read` reads them, in tick order."""
    rows = sorted(setpoints, key=lambda sp: (sp.tick, sp.drone_id))
    path.write_text("".join(json.dumps(sp.as_json()) + "\n" for sp in rows))
