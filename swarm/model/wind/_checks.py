"""Checks of the wind package's arguments for direct API use.

Every error is a ``ValueError`` whose message starts with the argument's name, so the
scenario loader can put the file and the key path in front of it
(``t.toml: wind.shear: expected one of 'none', 'power', 'log', got 'cubic'``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NoReturn

import numpy as np


def fail(name: str, message: str) -> NoReturn:
    """Raise ``ValueError("<name>: <message>")``."""
    raise ValueError(f"{name}: {message}")


def check_finite(name: str, value: object) -> float:
    """A real, finite number (not a bool) as a float."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        fail(name, f"expected a number, got {value!r}")
    number = float(value)
    if not math.isfinite(number):
        fail(name, f"expected a finite number, got {value!r}")
    return number


def check_choice(name: str, value: object, choices: tuple[str, ...]) -> None:
    """``value`` is one of ``choices``, the tuple its ``spec(choices=...)`` also names."""
    if value not in choices:
        listed = ", ".join(repr(c) for c in choices)
        fail(name, f"expected one of {listed}, got {value!r}")


def check_vector3(name: str, value: object) -> tuple[float, float, float]:
    """Three finite numbers as a tuple of floats."""
    if not isinstance(value, Sequence | np.ndarray) or isinstance(value, str) or len(value) != 3:
        fail(name, f"expected 3 numbers, got {value!r}")
    x, y, z = (check_finite(name, v) for v in value)
    return (x, y, z)
