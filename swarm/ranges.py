"""Plausible ranges of scenario keys, stated once as dataclass field metadata.

A field declared with :func:`spec` carries its unit, its meaning and, for a number, the
closed range ``[lo, hi]`` a real small-quadrotor scenario can have::

    mass_kg: float = spec(0.2, lo=0.01, hi=50.0, unit="kg", doc="m, the whole vehicle")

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
from decimal import Decimal
from typing import Any

MAX_DRONE_ID = 0xFFFF
"""The largest drone id: ids travel as 16 bits (:mod:`swarm.link.messages`)."""

RANGE, UNIT, DOC, CHOICES = "range", "unit", "doc", "choices"


def spec(default: Any = dataclasses.MISSING, *, doc: str, unit: str = "",
         lo: float | None = None, hi: float | None = None,
         choices: tuple[str, ...] | None = None,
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
    if choices is not None:
        meta[CHOICES] = choices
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
    # `not lo <= v <= hi` also refuses NaN.
    if not lo <= value <= hi:
        raise ValueError(f"{name}: {fmt(value)} is outside {range_text(lo, hi, unit)}")


def check_ranges(obj: Any) -> None:
    """Raise ``ValueError("<field>: <value> is outside [lo, hi] unit")`` for the first
    field of dataclass instance ``obj`` whose value leaves its :func:`spec` range, or
    ``ValueError("<field>: expected one of 'a', 'b', got 'c'")`` for one not among its
    choices."""
    for f in dataclasses.fields(obj):
        choices = f.metadata.get(CHOICES)
        if choices is not None and getattr(obj, f.name) not in choices:
            listed = ", ".join(repr(c) for c in choices)
            raise ValueError(f"{f.name}: expected one of {listed}, got "
                             f"{getattr(obj, f.name)!r}")
        bounds = f.metadata.get(RANGE)
        if bounds is not None:
            _check(f.name, getattr(obj, f.name), bounds[0], bounds[1],
                   f.metadata.get(UNIT, ""))
