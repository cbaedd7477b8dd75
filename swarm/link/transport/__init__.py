"""The message bus between drone processes: keys, endpoints, the :class:`Bus` and its
two implementations.

The rest of the code programs against the :class:`Bus` protocol, implemented twice:

* :class:`ZenohBus` (``zenoh_bus.py``): one Zenoh session per bus, peer mode on
  loopback by default. The only module of the project that imports :mod:`zenoh`.
* :class:`InProcessBus` (``memory.py``): buses made by one :class:`InProcessHub` deliver
  to each other synchronously, through the same encode/decode/filter code, with no
  socket: the whole drone, lock-step protocol included, runs on it in one process.

One job a module: ``keys.py`` the key expressions (the layout of a run's keys is
documented there), ``config.py`` :class:`Endpoints` and the shared command-line flags,
``bus.py`` the protocol, its counters and the delivery rules both buses share,
``security.py`` who a session is (``--tls``, ``--auth``) and Zenoh's access control. The
lock-step inbox that reads a bus's feeds is ``swarm.link.lockstep``.

Importing this package does not import Zenoh: :class:`ZenohBus` and
:func:`zenoh_config` load ``zenoh_bus`` on first use, so ``swarm run`` and the command
line's start need no Zenoh at all.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from swarm.link.transport.bus import Bus, BusStats, Feed, IdInUseError, QueueFeed
from swarm.link.transport.config import (
    MODES,
    Endpoints,
    add_endpoint_arguments,
    endpoints_from_args,
    free_tcp_endpoint,
)
from swarm.link.transport.keys import (
    MONITOR_HZ,
    REPORT_S,
    addressed_pattern,
    alive_key,
    alive_pattern,
    control_key,
    logs_key,
    monitor_key,
    monitor_pattern,
    report_key,
    report_pattern,
    shard_key,
    shard_members,
    shard_pattern,
    state_key,
    state_pattern,
    steer_key,
    tick_key,
)
from swarm.link.transport.memory import InProcessBus, InProcessHub

if TYPE_CHECKING:
    from swarm.link.transport.zenoh_bus import ZenohBus, zenoh_config

__all__ = [
    "MODES",
    "MONITOR_HZ",
    "REPORT_S",
    "Bus",
    "BusStats",
    "Endpoints",
    "Feed",
    "IdInUseError",
    "InProcessBus",
    "InProcessHub",
    "QueueFeed",
    "ZenohBus",
    "add_endpoint_arguments",
    "addressed_pattern",
    "alive_key",
    "alive_pattern",
    "control_key",
    "endpoints_from_args",
    "free_tcp_endpoint",
    "logs_key",
    "monitor_key",
    "monitor_pattern",
    "report_key",
    "report_pattern",
    "shard_key",
    "shard_members",
    "shard_pattern",
    "state_key",
    "state_pattern",
    "steer_key",
    "tick_key",
    "zenoh_config",
]

# Loaded on first use: zenoh_bus imports zenoh. (The lock-step inbox, which reads a
# bus's feeds, is swarm.link.lockstep's: this package does not name it, so no cycle.)
_LAZY = {
    "ZenohBus": "swarm.link.transport.zenoh_bus",
    "zenoh_config": "swarm.link.transport.zenoh_bus",
}


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # (the next lookup is a plain one)
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})
