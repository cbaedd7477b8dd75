"""The key expressions of a run, and how a key expression matches a key.

Keys (``<run>`` is a run id, ``[A-Za-z0-9_-]{1,32}``; ``<id>`` a drone id)::

    swarm/<run>/drone/<id>/state[/to_<ids>_]
                                    StateMessage, every tick; ``to_1_4_`` addresses it
                                    to drones 1 and 4, which subscribe only to what is
                                    addressed to them (neighbours' traffic only)
    swarm/<run>/drone/<id>/monitor  the same messages, at most MONITOR_HZ (the launcher's)
    swarm/<run>/drone/<id>/logs/**  a drone's log files, served after its run
    swarm/<run>/drone/<id>/report   LinkReport, a few a second (the cockpit's drone panel)
    swarm/<run>/tick                the star coordinator's combined tick messages
    swarm/<run>/shard/<ids>/states  a shard's combined tick messages (its drones' states;
                                    ``<ids>`` its drones', ``0-5``), to every other shard
    swarm/<run>/shard/<ids>/monitor the same, at most MONITOR_HZ (its drones' monitor
                                    copies, which subscribe_monitor hears with the rest)
    swarm/<run>/ctl                 ControlMessage
    swarm/<run>/alive/<id>          liveliness token of a running drone

A run id in every key keeps concurrent runs on one Zenoh mesh apart. Zenoh matches the
patterns itself; :func:`key_matches` does the same for the in-process hub, so both buses
deliver a message to the same subscriptions.
"""

from __future__ import annotations

import functools
import re
from collections.abc import Iterable

from swarm.link.messages import MAX_DRONE_ID, validate_run_id
from swarm.ranges import format_ids, parse_ids

MONITOR_HZ = 60.0
"""A drone puts at most this many states a second on its monitor key (and always its
last): enough for a watcher's progress and stall checks, whatever the lock-step speed."""

REPORT_S = 0.5
"""A drone puts its link report on its report key this often [s] (and at its end)."""


def _check_drone_id(drone_id: int) -> int:
    if isinstance(drone_id, bool) or not isinstance(drone_id, int):
        raise ValueError(f"drone id: expected an int, got {drone_id!r}")
    if not 0 <= drone_id <= MAX_DRONE_ID:
        raise ValueError(f"drone id: expected 0..{MAX_DRONE_ID}, got {drone_id}")
    return drone_id


def state_key(run_id: str, drone_id: int, to: Iterable[int] | None = None) -> str:
    """Where drone ``drone_id`` publishes its state: ``swarm/<run>/drone/<id>/state``,
    or with ``to`` (drone ids) ``.../state/to_<id>_<id>_``, which also reaches the drones
    that subscribe with :func:`addressed_pattern`."""
    return _state_key(run_id, drone_id, None if to is None else tuple(sorted(set(to))))


@functools.lru_cache(maxsize=1024)  # (called for every publication)
def _state_key(run_id: str, drone_id: int, to: tuple[int, ...] | None) -> str:
    key = f"swarm/{validate_run_id(run_id)}/drone/{_check_drone_id(drone_id)}/state"
    if to is None:
        return key
    return key + "/to_" + "".join(f"{_check_drone_id(i)}_" for i in to)


def state_pattern(run_id: str, sender: int | None = None) -> str:
    """``swarm/<run>/drone/*/state/**``: every state in the run, however addressed (or
    only drone ``sender``'s)."""
    who = "*" if sender is None else _check_drone_id(sender)
    return f"swarm/{validate_run_id(run_id)}/drone/{who}/state/**"


def addressed_pattern(run_id: str, drone_id: int) -> str:
    """``swarm/<run>/drone/*/state/$*_<id>_$*``: the states addressed to ``drone_id``
    (``$*`` matches any part of a chunk: ``to_1_4_`` matches for 1 and 4, not 14)."""
    return f"swarm/{validate_run_id(run_id)}/drone/*/state/$*_{_check_drone_id(drone_id)}_$*"


def monitor_key(run_id: str, drone_id: int) -> str:
    """``swarm/<run>/drone/<id>/monitor``: drone ``drone_id``'s states, thinned in time,
    for whoever watches the run without flying in it (the launcher)."""
    return f"swarm/{validate_run_id(run_id)}/drone/{_check_drone_id(drone_id)}/monitor"


def monitor_pattern(run_id: str) -> str:
    """``swarm/<run>/drone/*/monitor``: every drone's monitor key in the run."""
    return f"swarm/{validate_run_id(run_id)}/drone/*/monitor"


def report_key(run_id: str, drone_id: int) -> str:
    """``swarm/<run>/drone/<id>/report``: drone ``drone_id``'s own account of its link."""
    return f"swarm/{validate_run_id(run_id)}/drone/{_check_drone_id(drone_id)}/report"


def report_pattern(run_id: str) -> str:
    """``swarm/<run>/drone/*/report``: every drone's link reports in the run."""
    return f"swarm/{validate_run_id(run_id)}/drone/*/report"


def logs_key(run_id: str, drone_id: int) -> str:
    """``swarm/<run>/drone/<id>/logs``: where a drone that flew on another machine serves
    its log files once its run is over (``Bus.serve_files``)."""
    return f"swarm/{validate_run_id(run_id)}/drone/{_check_drone_id(drone_id)}/logs"


def alive_key(run_id: str, drone_id: int) -> str:
    """``swarm/<run>/alive/<id>``: the liveliness token of a running drone."""
    return f"swarm/{validate_run_id(run_id)}/alive/{_check_drone_id(drone_id)}"


def alive_pattern(run_id: str) -> str:
    """``swarm/<run>/alive/*``: every liveliness token of the run."""
    return f"swarm/{validate_run_id(run_id)}/alive/*"


def tick_key(run_id: str) -> str:
    """``swarm/<run>/tick``: the star coordinator's combined tick messages."""
    return f"swarm/{validate_run_id(run_id)}/tick"


def shard_key(run_id: str, drone_ids: Iterable[int], monitor: bool = False) -> str:
    """``swarm/<run>/shard/<ids>/states``: the combined tick messages of the shard of
    ``drone_ids`` (``<ids>`` as ``format_ids`` writes them, ``0-5``; ``.../monitor``: its
    monitor copies). The key names every drone the shard speaks for: a receiver drops a
    message with any other drone's state in it (:func:`shard_members`), and access
    control lets only that shard's identity put on it."""
    return _shard_key(run_id, tuple(sorted(set(drone_ids))), monitor)


@functools.lru_cache(maxsize=64)  # (called for every publication)
def _shard_key(run_id: str, drone_ids: tuple[int, ...], monitor: bool) -> str:
    if not drone_ids:
        raise ValueError("shard key: a shard has at least one drone")
    for i in drone_ids:
        _check_drone_id(i)
    return (f"swarm/{validate_run_id(run_id)}/shard/{format_ids(drone_ids)}/"
            + ("monitor" if monitor else "states"))


@functools.lru_cache(maxsize=256)  # (called for every message received)
def shard_members(key: str) -> frozenset[int] | None:
    """The drones a shard key speaks for (:func:`shard_key`), None for a key that is no
    shard's, and none (an empty set: nothing it carries is taken) for a shard key whose
    ids do not parse."""
    chunks = key.split("/")
    if len(chunks) != 5 or chunks[2] != "shard":
        return None
    try:
        return frozenset(parse_ids(chunks[3]))
    except ValueError:
        return frozenset()


def shard_pattern(run_id: str, monitor: bool = False) -> str:
    """Every shard's combined tick messages of the run (or monitor copies)."""
    return f"swarm/{validate_run_id(run_id)}/shard/*/" + ("monitor" if monitor else "states")


def control_key(run_id: str) -> str:
    """``swarm/<run>/ctl``: the run's control channel."""
    return f"swarm/{validate_run_id(run_id)}/ctl"


def steer_key(run_id: str) -> str:
    """``swarm/<run>/steer``: pilots' setpoints for the run's drones."""
    return f"swarm/{validate_run_id(run_id)}/steer"


def gate_key(run_id: str) -> str:
    """``swarm/<run>/gate``: a cockpit launch's gate (the last tick to fly, the actions)."""
    return f"swarm/{validate_run_id(run_id)}/gate"


def _id_from_key(key: str) -> int | None:
    """The drone id in ``swarm/<run>/drone/<id>/state`` or ``swarm/<run>/alive/<id>``."""
    chunks = key.split("/")
    if len(chunks) < 4 or not (chunks[3].isascii() and chunks[3].isdigit()):
        return None
    value = int(chunks[3])
    return value if value <= MAX_DRONE_ID else None


# ----------------------------------------------------------------------------- matching


def key_matches(pattern: str, key: str) -> bool:
    """Whether the key expression ``pattern`` matches ``key``, as Zenoh decides it for
    the patterns above: ``*`` stands for exactly one non-empty chunk, ``**`` for any
    number of chunks (none included: ``a/**`` matches ``a``), and ``$*`` for any part of
    one chunk (``$*_4_$*`` matches ``to_4_12_``, not ``to_14_``)."""
    return _match(_chunks(pattern), tuple(key.split("/")))


@functools.lru_cache(maxsize=256)  # (the hub matches every publication against each)
def _chunks(pattern: str) -> tuple[str | re.Pattern[str], ...]:
    """A pattern's chunks; those with ``$*`` compiled to a regular expression."""
    return tuple(
        re.compile("".join(".*" if part == "$*" else re.escape(part)
                           for part in re.split(r"(\$\*)", chunk)))
        if "$*" in chunk else chunk
        for chunk in pattern.split("/"))


def _match(pattern: tuple[str | re.Pattern[str], ...], key: tuple[str, ...]) -> bool:
    if not pattern:
        return not key
    head, rest = pattern[0], pattern[1:]
    if head == "**":
        return any(_match(rest, key[i:]) for i in range(len(key) + 1))
    if not key:
        return False
    chunk = key[0]
    if isinstance(head, re.Pattern):
        ok = head.fullmatch(chunk) is not None
    else:
        ok = chunk != "" if head == "*" else head == chunk
    return ok and _match(rest, key[1:])
