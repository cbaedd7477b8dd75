"""Plausible ranges of scenario keys, stated once as dataclass field metadata.

A field declared with :func:`spec` carries its unit, its meaning and, for a number, the
closed range ``[lo, hi]`` a real small-quadrotor scenario can have::

    mass_kg: float = spec(0.2, lo=0.01, hi=50.0, unit="kg", doc="m, the whole vehicle")

A field with a few choices is annotated with a ``Literal`` (its choices, stated once,
:func:`choices_of`)::

    Shear = Literal["none", "power", "log"]
    shear: Shear = spec("none", doc="mean-wind profile with altitude")

:func:`check_ranges` (called from the dataclasses' ``__post_init__``) refuses a value
outside with a message that starts with the field name, so the scenario loader can put
the file and the key path in front of it::

    bad.toml: vehicle.arm_m: 1e9 is outside [0.01, 5] m

``swarm check`` and ``docs/scenario_keys.py`` (which writes ``docs/scenarios.md``) read
the same metadata. The ranges are generous but finite: they keep a value that no
quadrotor has (an arm of 1e9 m, a drag of 1e300) from flying the engine into NaN.
"""

from __future__ import annotations

import dataclasses
import numbers
import typing
from collections.abc import Iterable
from decimal import Decimal
from typing import Any

MAX_DRONE_ID = 0xFFFF
"""The largest drone id: ids travel as 16 bits (:mod:`swarm.link.messages`)."""


def parse_ids(text: str) -> tuple[int, ...]:
    """Drone ids from ``"0-11"`` or ``"0,2,5-7"`` (ranges inclusive), sorted, once each.

    Raises:
        ValueError: a part that is neither an id nor ``lo-hi`` with ``lo <= hi``, or an
            id past ``MAX_DRONE_ID``.
    """
    ids: set[int] = set()
    for part in text.split(","):
        lo, sep, hi = part.strip().partition("-")
        if not (lo.isdigit() and (hi.isdigit() if sep else True)):
            raise ValueError(f"{part.strip()!r}: expected an id or a range lo-hi, "
                             "e.g. 0-11 or 0,2,5-7")
        a, b = int(lo), int(hi) if sep else int(lo)
        if a > b or b > MAX_DRONE_ID:
            raise ValueError(f"{part.strip()!r}: expected lo <= hi <= {MAX_DRONE_ID}")
        ids.update(range(a, b + 1))
    return tuple(sorted(ids))


def format_ids(ids: Iterable[int]) -> str:
    """The shortest :func:`parse_ids` text of ``ids``: runs of consecutive ids as
    ``lo-hi``, ``"0-5,8,10-11"`` (``parse_ids`` reads it back sorted, once each)."""
    parts: list[list[int]] = []
    run: list[int] = []
    for i in sorted(set(ids)):
        if run and i != run[-1] + 1:
            parts.append(run)
            run = []
        run.append(i)
    if run:
        parts.append(run)
    return ",".join(str(r[0]) if len(r) == 1 else f"{r[0]}-{r[-1]}" for r in parts)


def names_drone(drones: tuple[int, ...], drone_id: int) -> bool:
    """Whether a key's list of ``drones`` (a gust's, a push's, a plant's) takes in drone
    ``drone_id``: an empty list names every drone."""
    return not drones or drone_id in drones

RANGE, UNIT, DOC = "range", "unit", "doc"


def spec(default: Any = dataclasses.MISSING, *, doc: str, unit: str = "",
         lo: float | None = None, hi: float | None = None,
         default_factory: Any = dataclasses.MISSING, **metadata: Any) -> Any:
    """A dataclass field with its documentation and, given ``lo`` and ``hi``, its range.

    For a tuple field the range holds for every number in it (nested tuples too); a
    ``None`` value (an optional key left out) is not checked.
    """
    meta: dict[str, Any] = {DOC: doc, UNIT: unit, **metadata}
    if (lo is None) != (hi is None):
        raise TypeError("spec: give both lo and hi, or neither")
    if lo is not None:
        meta[RANGE] = (lo, hi)
    if default_factory is not dataclasses.MISSING:
        return dataclasses.field(default_factory=default_factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def fmt(x: float) -> str:
    """A number as a person writes it: ``0.01``, ``5``, ``1e9``, ``1e-300``."""
    if isinstance(x, int) and not isinstance(x, bool):
        if abs(x) < 10**20:
            return str(x)
        return _short(f"{Decimal(x):.6g}")  # a TOML integer may have 400 digits
    return _short(f"{x:.6g}")


def _short(s: str) -> str:
    """``1e+09`` as ``1e9``, ``1.50000e-300`` as ``1.5e-300``."""
    if "e" in s:
        mantissa, exponent = s.split("e")
        if "." in mantissa:
            mantissa = mantissa.rstrip("0").rstrip(".")
        s = f"{mantissa}e{int(exponent)}"
    return s


def range_text(lo: float, hi: float, unit: str) -> str:
    """``[0.01, 5] m``."""
    return f"[{fmt(lo)}, {fmt(hi)}]" + (f" {unit}" if unit else "")


def _check(name: str, value: Any, lo: float, hi: float, unit: str) -> None:
    if value is None:
        return
    if isinstance(value, tuple | list):
        for i, v in enumerate(value):
            _check(f"{name}[{i}]", v, lo, hi, unit)
        return
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name}: expected a number, got {value!r}")
    x = typing.cast(float, value)
    # `not lo <= x <= hi` also refuses NaN.
    if not lo <= x <= hi:
        raise ValueError(f"{name}: {fmt(x)} is outside {range_text(lo, hi, unit)}")


def choices_of(cls: type) -> dict[str, tuple[Any, ...]]:
    """The choices of each field of dataclass ``cls`` annotated with a ``Literal`` (or an
    alias of one), by field name."""
    if cls not in _CHOICES:  # (once a class: every __post_init__ asks)
        hints = typing.get_type_hints(cls)
        _CHOICES[cls] = {f.name: typing.get_args(hints[f.name]) for f in dataclasses.fields(cls)
                         if typing.get_origin(hints[f.name]) is typing.Literal}
    return _CHOICES[cls]


_CHOICES: dict[type, dict[str, tuple[Any, ...]]] = {}


def check_ranges(obj: Any) -> None:
    """Raise ``ValueError("<field>: <value> is outside [lo, hi] unit")`` for the first
    field of dataclass instance ``obj`` whose value leaves its :func:`spec` range (or is
    not a number), or ``ValueError("<field>: expected one of 'a', 'b', got 'c'")`` for one
    not among its ``Literal``'s choices."""
    options = choices_of(type(obj))
    for f in dataclasses.fields(obj):
        choices = options.get(f.name)
        if choices is not None and getattr(obj, f.name) not in choices:
            listed = ", ".join(repr(c) for c in choices)
            raise ValueError(f"{f.name}: expected one of {listed}, got "
                             f"{getattr(obj, f.name)!r}")
        bounds = f.metadata.get(RANGE)
        if bounds is not None:
            _check(f.name, getattr(obj, f.name), bounds[0], bounds[1],
                   f.metadata.get(UNIT, ""))
