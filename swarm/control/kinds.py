"""The flight controllers a scenario can select (``controller.kind``): the built-in ones,
compiled into the engine's kernel, and the ones users register, in plain Python.

Every controller sits in the same cascade (:mod:`swarm.control.cascade`): the outer
position loop turns the reference into a *target* for the inner loops, the inner loops
turn the target into the inputs ``u = [u1 N, u2, u3, u4 N m]``, and the allocation
turns those into rotor speeds. A kind is its inner loops (and, for ``mpc``, its outer
loop), its parameters (the scenario's ``[controller.<kind>]`` table, a frozen dataclass
validated like every other table) and its state.

A user's controller is a class with one method::

    class MyInnerLoops:
        def __init__(self, params, vehicle, dt): ...   # params: its [controller.<kind>]
        def step(self, x, target) -> u: ...             # x (12,), target (TARGET,), u (4,)

``target`` holds ``[z_r, z_r', z_r'', theta_d, phi_d, psi_d]``
(:mod:`swarm.control.layout`). It is registered with :func:`register` and then selected
like a built-in kind. Every engine runs the same kernel, which calls a registered
controller through ``numba.objmode``: it works in ``swarm run``, ``swarm launch`` and a
batch alike, at the cost of a Python call per drone and tick (``bench/controllers.py``
measures it). An optional method ``applied(u)`` is told the inputs the allocation
actually applied (after saturation), as an observer needs.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import sys
import weakref
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

BUILTIN = ("ladrc", "pd", "adaptive_ladrc", "scheduled_ladrc", "smc", "backstepping", "mpc")
"""The built-in kinds, in the order of their codes in the kernel (all compiled; ``mpc``'s
QP is solved in Python, by OSQP, at its own rate)."""
K_LADRC, K_PD, K_ADAPTIVE, K_SCHEDULED, K_SMC, K_BACKSTEPPING, K_MPC = range(len(BUILTIN))
K_PYTHON = 100  # a registered (plain Python) kind



class InnerLoops(Protocol):
    """One drone's inner loops, written by a user (see the module docstring)."""

    def step(self, x: np.ndarray, target: np.ndarray) -> np.ndarray: ...


@dataclass(frozen=True)
class Kind:
    """A selectable controller."""

    name: str
    code: int  # the kernel's dispatch code (K_*)
    params: type | None = None  # the dataclass of its [controller.<name>] table
    factory: Callable[..., InnerLoops] | None = None  # registered kinds: one drone's loops
    doc: str = ""


_REGISTERED: dict[str, Kind] = {}


def register(name: str, factory: Callable[..., InnerLoops], params: type | None = None,
             doc: str = "") -> Kind:
    """Make ``name`` a ``controller.kind``: ``factory(params, vehicle, dt)`` builds one
    drone's :class:`InnerLoops`; ``params`` (a frozen dataclass, optional) is its
    ``[controller.<name>]`` table. Registering the same name again replaces it."""
    if not name.isidentifier() or name in BUILTIN or name in ("position", "kind", "module"):
        raise ValueError(f"controller kind {name!r}: must be a new identifier "
                         f"(built-in: {', '.join(BUILTIN)})")
    kind = Kind(name, K_PYTHON, params, factory, doc)
    _REGISTERED[name] = kind
    return kind


def registered() -> dict[str, Kind]:
    """The kinds users registered, by name."""
    return dict(_REGISTERED)


def names() -> tuple[str, ...]:
    """Every selectable kind: the built-in ones, then the registered ones."""
    return (*BUILTIN, *_REGISTERED)


def code(name: str) -> int:
    """The kernel's code for kind ``name``."""
    if name in BUILTIN:
        return BUILTIN.index(name)
    if name in _REGISTERED:
        return K_PYTHON
    raise ValueError(f"kind: expected one of {', '.join(repr(n) for n in names())}, got "
                     f"{name!r} (a user's controller is registered by "
                     "swarm.control.kinds.register, or --controller-module FILE)")


def load_module(spec: str) -> None:
    """Import a module that registers controllers: a ``.py`` file, or a dotted module
    name on ``sys.path``. Importing it twice runs it once."""
    path = Path(spec)
    if spec.endswith(".py"):
        if not path.is_file():
            raise FileNotFoundError(f"{spec}: no such controller module")
        digest = hashlib.sha256(str(path.resolve()).encode()).hexdigest()[:16]
        name = f"swarm_user_{digest}"
        if name in sys.modules:
            return
        loader = importlib.util.spec_from_file_location(name, path)
        assert loader is not None and loader.loader is not None
        module = importlib.util.module_from_spec(loader)
        sys.modules[name] = module
        try:
            loader.loader.exec_module(module)
        except BaseException:
            del sys.modules[name]
            raise
    else:
        importlib.import_module(spec)


def load_modules(specs: list[str], flag: str = "--controller-module") -> None:
    """:func:`load_module` of each; a ValueError naming ``flag``, the module and what
    went wrong if one cannot be imported."""
    for spec in specs:
        try:
            load_module(spec)
        except (OSError, ImportError, SyntaxError, ValueError) as exc:
            raise ValueError(f"{flag} {spec}: {type(exc).__name__}: {exc}") from None


# ----------------------------------------------------------- the kernel's Python bridge
#
# A drone set that holds registered controllers puts one instance per drone in _SLOTS
# and writes its slot number in the drone's gains; the kernel passes it back to
# _python_step. Slots are freed when the drone set is.

_SLOTS: dict[int, Any] = {}
_next_slot = 0


def claim_slots(owner: object, loops: list[Any]) -> list[int]:
    """Slots for ``loops`` (one drone's inner loops each), freed with ``owner``."""
    global _next_slot
    out = []
    for lp in loops:
        _SLOTS[_next_slot] = lp
        out.append(_next_slot)
        _next_slot += 1
    weakref.finalize(owner, _free, tuple(out))
    return out


def _free(slots: tuple[int, ...]) -> None:
    for s in slots:
        _SLOTS.pop(s, None)


def python_step(slot: int, x: np.ndarray, target: np.ndarray, u: np.ndarray) -> None:
    """Called by the kernel (objmode): the registered inner loops of ``slot``."""
    out = np.asarray(_SLOTS[slot].step(x, target), dtype=np.float64)
    if out.shape != (4,):
        raise ValueError(f"a controller's step must return 4 inputs, got shape {out.shape}")
    u[:] = out


def python_outer(slot: int, x: np.ndarray, ref: np.ndarray, out: np.ndarray) -> None:
    """Called by the kernel (objmode): the horizontal acceleration command of a Python
    outer loop (the ``mpc`` kind's solver) into ``out (2,)``."""
    out[0], out[1] = _SLOTS[slot].solve(x, ref)


def python_applied(slot: int, u: np.ndarray) -> None:
    """Called by the kernel (objmode): tell the loops what was applied, if they ask."""
    lp = _SLOTS[slot]
    if hasattr(lp, "applied"):
        lp.applied(u.copy())
