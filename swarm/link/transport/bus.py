"""What every bus is: the :class:`Bus` protocol, its counters, and the code both buses
share (decoding, filtering, counting, the liveliness view, the feeds' contract).

Delivery rules, common to both buses: a bus never receives what it published itself
(Zenoh: ``allowed_origin=Locality.REMOTE``, so another process, a viewer or a recorder,
still receives everything); payloads that do not decode, carry another schema version,
another run id, or a drone id that disagrees with their key are counted in
:attr:`Bus.stats` and dropped, never raised; an exception raised by a user callback is
logged and counted (``callback_errors``) and does not stop delivery. All of it lives in
:class:`_BusCore`, so the in-process bus filters exactly as the Zenoh one does.
"""

from __future__ import annotations

import hashlib
import json
import logging
import queue
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, fields
from typing import Any, Protocol, Self, runtime_checkable

from swarm.link.messages import (
    ControlMessage,
    GateMessage,
    LinkReport,
    MessageError,
    SchemaVersionError,
    StateHead,
    StateMessage,
    SteerMessage,
    decode_control,
    decode_gate,
    decode_report,
    decode_state,
    decode_steer,
    peek_state,
    split_tick,
    validate_run_id,
)
from swarm.link.transport.keys import _id_from_key, shard_members

log = logging.getLogger(__name__)


class IdInUseError(RuntimeError):
    """A liveliness token for this drone id is already alive in this run."""


@dataclass(frozen=True)
class BusStats:
    """Counters of one bus (a snapshot)."""

    sent: int = 0
    """Messages published (state, monitor, control and tick; not ``publish_raw``)."""
    received: int = 0
    """Valid messages handed to a callback or a feed."""
    malformed: int = 0
    """Payloads that did not decode, or whose drone id disagrees with their key (a
    shard's message: a drone its key does not name)."""
    foreign_run: int = 0
    """Valid messages of another run id (on this run's keys)."""
    wrong_version: int = 0
    """Payloads with another schema version."""
    callback_errors: int = 0
    """Exceptions raised by user callbacks (logged, then ignored)."""


class Feed(Protocol):
    """Where a :class:`swarm.link.lockstep.StateInbox` takes its states from."""

    def get(self, timeout_s: float) -> tuple[list[tuple[StateMessage, float]], bool]:
        """The states that arrived (each with ``time.monotonic()`` of its arrival) and
        whether :meth:`wake` was called: waits up to about ``timeout_s`` [s] for the
        first (0: not at all), then takes every one queued. Reader's thread only."""
        ...

    def wake(self) -> None:
        """Make a :meth:`get` in progress (or the next one) return (any thread)."""
        ...


def each_state(callback: Callable[[StateMessage], None],
               ) -> Callable[[int, list[StateMessage]], None]:
    """A combined message's callback (``(tick, states)``) that calls ``callback`` with
    each of its states: a shard's monitor copies reach ``subscribe_monitor``'s callbacks
    one state at a time, as a drone's do."""
    def each(_tick: int, states: list[StateMessage]) -> None:
        for m in states:
            callback(m)
    return each


class QueueFeed:
    """A :class:`Feed` that other threads fill with :meth:`put`, e.g. a bus callback:
    ``bus.subscribe_states(feed.put)``. It only enqueues, on a C queue, so the
    transport thread takes no Python lock and wakes no condition."""

    def __init__(self) -> None:
        self._queue: queue.SimpleQueue[tuple[StateMessage, float] | None] = queue.SimpleQueue()

    def put(self, msg: StateMessage) -> None:
        """Queue ``msg`` (any thread)."""
        self._queue.put((msg, time.monotonic()))

    def wake(self) -> None:
        self._queue.put(None)

    def get(self, timeout_s: float) -> tuple[list[tuple[StateMessage, float]], bool]:
        got, woken = [], False
        try:
            item = self._queue.get(timeout=timeout_s) if timeout_s > 0 else self._queue.get_nowait()
            while True:
                if item is None:
                    woken = True
                else:
                    got.append(item)
                item = self._queue.get_nowait()
        except queue.Empty:
            pass
        return got, woken


@runtime_checkable
class Bus(Protocol):
    """What drone processes, the launcher and the viewer program against: everything
    ``agents.drone.Drone`` and ``swarm.link.launch`` call on a bus."""

    run_id: str

    @property
    def stats(self) -> BusStats:
        """A snapshot of the counters."""
        ...

    @property
    def zid(self) -> str:
        """The bus's session id (hex), unique among the buses it can reach."""
        ...

    def publish_state(self, msg: StateMessage, to: Iterable[int] | None = None) -> None:
        """Publish a state on ``state_key(run, msg.drone_id, to)``."""
        ...

    def subscribe_states(self, callback: Callable[[StateMessage], None],
                         sender: int | None = None) -> None:
        """Call ``callback`` for every valid state of the run not published by this bus
        (or only for drone ``sender``'s), however addressed.

        The callback runs on a transport thread (or, in-process, in the publisher's).
        """
        ...

    def subscribe_state_payloads(self, callback: Callable[[StateHead, bytes], None]) -> None:
        """As :meth:`subscribe_states` for a relay: ``callback(head, payload)`` gets the
        scalars of each valid state and its payload as it came, arrays not decoded."""
        ...

    def state_feed(self, for_id: int | None = None) -> Feed:
        """The run's states from other buses as a :class:`Feed`, decoded and filtered on
        the reader's thread; with ``for_id`` only those addressed to that drone."""
        ...

    def publish_tick(self, tick: int, payloads: list[bytes]) -> None:
        """Publish one tick's state payloads of several drones as one message (star)."""
        ...

    def subscribe_ticks(self, callback: Callable[[int, list[StateMessage]], None],
                        keep: Callable[[int, int], bool] | None = None) -> None:
        """Call ``callback(tick, states)`` for every valid combined tick message;
        ``keep(drone_id, flags)`` says which states to decode (None: all)."""
        ...

    def tick_feed(self, keep: Callable[[int, int], bool] | None = None) -> Feed:
        """As :meth:`state_feed`, for the combined tick messages (``keep`` is called on
        the reader's thread)."""
        ...

    def publish_shard(self, drone_ids: tuple[int, ...], tick: int, payloads: list[bytes],
                      monitor: bool = False) -> None:
        """Publish one tick's state payloads of the shard of ``drone_ids`` as one
        message on ``shard_key(run, drone_ids)``, to every other shard; ``monitor``:
        their monitor copies, on ``shard_key(run, drone_ids, monitor=True)``."""
        ...

    def shard_feed(self, keep: Callable[[int, int], bool] | None = None) -> Feed:
        """Every other shard's combined tick messages as a :class:`Feed` of their
        states; ``keep(drone_id, flags)`` says which to decode (None: all; called on the
        reader's thread)."""
        ...

    def publish_monitor(self, msg: StateMessage) -> None:
        """Publish a state on ``monitor_key(run, msg.drone_id)``."""
        ...

    def subscribe_monitor(self, callback: Callable[[StateMessage], None]) -> None:
        """As :meth:`subscribe_states`, for the monitor keys: each drone's, and each
        state of a shard's combined monitor copies."""
        ...

    def publish_control(self, msg: ControlMessage) -> None:
        """Publish a control message on ``control_key(run)``."""
        ...

    def subscribe_control(self, callback: Callable[[ControlMessage], None]) -> None:
        """Call ``callback`` for every valid control message not published by this bus."""
        ...

    def publish_steer(self, msg: SteerMessage) -> None:
        """Publish a steering setpoint on ``steer_key(run)``."""
        ...

    def subscribe_steer(self, callback: Callable[[SteerMessage], None]) -> None:
        """Call ``callback`` for every well-formed setpoint of this run from another bus
        (well-formed, not trusted: the drone checks it against its scenario)."""
        ...

    def publish_gate(self, msg: GateMessage) -> None:
        """Publish a cockpit launch's gate on ``gate_key(run)``."""
        ...

    def subscribe_gate(self, callback: Callable[[GateMessage], None]) -> None:
        """Call ``callback`` for every valid gate message of this run from another bus."""
        ...

    def publish_report(self, msg: LinkReport) -> None:
        """Publish a drone's link report on ``report_key(run, msg.drone_id)``."""
        ...

    def subscribe_reports(self, callback: Callable[[LinkReport], None]) -> None:
        """Call ``callback`` for every valid link report of this run from another bus
        (one whose drone id disagrees with its key is counted malformed)."""
        ...

    def publish_raw(self, key: str, payload: bytes) -> None:
        """Put arbitrary bytes on any key (fault injection, tests); not counted."""
        ...

    def declare_alive(self, drone_id: int, timeout_s: float = 1.0) -> None:
        """Hold the liveliness token of ``drone_id`` until :meth:`close`.

        Raises:
            IdInUseError: a token for that id is already alive in this run.
        """
        ...

    def withdraw_alive(self, drone_id: int) -> None:
        """Undeclare the token :meth:`declare_alive` declared for ``drone_id`` (a shard's
        drone that stopped before the others); watchers see it go. None held: nothing."""
        ...

    def watch_alive(self, callback: Callable[[int, bool], None]) -> None:
        """Call ``callback(drone_id, alive)`` on every join and leave, starting with the
        tokens alive now (this bus's own included)."""
        ...

    def alive_ids(self) -> set[int]:
        """The ids whose tokens are alive, as this bus sees them now."""
        ...

    def wait_alive(self, ids: Iterable[int], timeout_s: float) -> set[int]:
        """Block until every id in ``ids`` is alive or ``timeout_s`` passed; the missing."""
        ...

    def serve_files(self, key: str, files: dict[str, bytes],
                    on_bye: Callable[[], None]) -> None:
        """Answer queries on ``key/**`` with ``files`` (see :func:`file_answer`)."""
        ...

    def fetch(self, key: str, timeout_s: float) -> bytes | None:
        """The first answer to a query on ``key`` within ``timeout_s`` [s], or None."""
        ...

    def close(self) -> None:
        """Release everything; idempotent."""
        ...

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` was called: every publication then raises RuntimeError."""
        ...

    def __enter__(self) -> Bus: ...

    def __exit__(self, *exc: object) -> None: ...


# ------------------------------------------------------------------------ file serving


def file_index(files: dict[str, bytes]) -> bytes:
    """The ``key/index`` answer of :meth:`Bus.serve_files`: a JSON object
    ``{name: {"sha256", "bytes"}}``."""
    return json.dumps({n: {"sha256": hashlib.sha256(b).hexdigest(), "bytes": len(b)}
                       for n, b in files.items()}).encode()


def file_answer(key: str, asked: str, files: dict[str, bytes],
                index: bytes) -> tuple[str, bytes, bool] | None:
    """What :meth:`Bus.serve_files` answers to a query on ``asked`` (under ``key/``):
    ``key/index`` the :func:`file_index`, ``key/file/<name>`` that file's bytes,
    ``key/bye`` (the fetcher has all it needs) nothing.

    Returns:
        The reply's key and payload, and whether it was the bye (the server calls its
        ``on_bye`` once the reply is out); None: no such file.
    """
    what = asked[len(key) + 1:]
    if what == "index":
        return f"{key}/index", index, False
    if what == "bye":
        return f"{key}/bye", b"", True
    if what.startswith("file/") and what[5:] in files:
        return f"{key}/{what}", files[what[5:]], False
    return None


# ---------------------------------------------------------------------- the shared core


class _BusCore:
    """Decoding, filtering, counting and the liveliness view shared by both buses."""

    def __init__(self, run_id: str) -> None:
        self.run_id = validate_run_id(run_id)
        self._counts = dict.fromkeys((f.name for f in fields(BusStats)), 0)
        self._count_lock = threading.Lock()
        self._alive: set[int] = set()
        self._alive_changed = threading.Condition()
        self._closed = False

    # counters ------------------------------------------------------------------------
    def _count(self, name: str) -> None:
        with self._count_lock:
            self._counts[name] += 1

    @property
    def stats(self) -> BusStats:
        """A snapshot of the counters."""
        with self._count_lock:
            return BusStats(**self._counts)

    @property
    def closed(self) -> bool:
        """Whether the bus was closed (every publication then raises RuntimeError)."""
        return self._closed

    # inbound -------------------------------------------------------------------------
    def _call(self, callback: Callable[..., None], *args: object) -> None:
        try:
            callback(*args)
        except Exception:
            self._count("callback_errors")
            log.exception("bus callback %r raised; message dropped", callback)

    def _decode(self, payload: bytes, decoder: Callable[[bytes], Any]) -> Any:
        """Decode a payload of this run, or count why not and return None."""
        if self._closed:
            return None
        try:
            msg = decoder(payload)
        except SchemaVersionError:
            self._count("wrong_version")
            return None
        except MessageError:
            self._count("malformed")
            return None
        run_id = msg[0] if isinstance(msg, tuple) else msg.run_id
        if run_id != self.run_id:
            self._count("foreign_run")
            return None
        return msg

    def _state_of(self, key: str, payload: bytes,
                  decoder: Callable[[bytes], Any] = decode_state) -> Any:
        """The valid state a sample carries (``decoder``'s result: a message, or only
        its head), or None (counted)."""
        msg = self._decode(payload, decoder)
        if msg is None:
            return None
        if _id_from_key(key) != msg.drone_id:
            self._count("malformed")
            return None
        self._count("received")
        return msg

    def _tick_states(self, key: str, payload: bytes, keep: Callable[[int, int], bool] | None
                     ) -> tuple[int, list[StateMessage]] | None:
        """The tick and the kept states of a combined tick message, or None (counted).
        On a shard's key every state must be of a drone the key names
        (:func:`shard_members`), as a drone's state must be of the drone its key names."""
        got = self._decode(payload, split_tick)
        if got is None:
            return None
        members = shard_members(key)
        if members is not None and any(e.drone_id not in members for e in got[2]):
            self._count("malformed")
            return None
        self._count("received")
        return got[1], [decode_state(e.payload) for e in got[2]
                        if keep is None or keep(e.drone_id, e.flags)]

    def _states_of_state(self, key: str, payload: bytes) -> list[StateMessage]:
        """What a state feed takes from one sample: its valid state, or nothing."""
        msg = self._state_of(key, payload)
        return [] if msg is None else [msg]

    def _states_of_tick(self, keep: Callable[[int, int], bool] | None
                        ) -> Callable[[str, bytes], list[StateMessage]]:
        """What a tick feed takes from one sample: the states ``keep`` keeps."""
        def states(key: str, payload: bytes) -> list[StateMessage]:
            got = self._tick_states(key, payload, keep)
            return [] if got is None else got[1]
        return states

    def _on_state(self, key: str, payload: bytes, callback: Callable[[StateMessage], None]) -> None:
        msg = self._state_of(key, payload)
        if msg is not None:
            self._call(callback, msg)

    def _on_state_payload(self, key: str, payload: bytes,
                          callback: Callable[[StateHead, bytes], None]) -> None:
        head = self._state_of(key, payload, peek_state)
        if head is not None:
            self._call(callback, head, payload)

    def _on_control(self, payload: bytes, callback: Callable[[ControlMessage], None]) -> None:
        msg = self._decode(payload, decode_control)
        if msg is not None:
            self._count("received")
            self._call(callback, msg)

    def _on_steer(self, payload: bytes, callback: Callable[[SteerMessage], None]) -> None:
        msg = self._decode(payload, decode_steer)
        if msg is not None:
            self._count("received")
            self._call(callback, msg)

    def _on_gate(self, payload: bytes, callback: Callable[[GateMessage], None]) -> None:
        msg = self._decode(payload, decode_gate)
        if msg is not None:
            self._count("received")
            self._call(callback, msg)

    def _on_report(self, key: str, payload: bytes,
                   callback: Callable[[LinkReport], None]) -> None:
        msg = self._state_of(key, payload, decode_report)
        if msg is not None:
            self._call(callback, msg)

    def _on_tick(self, key: str, payload: bytes,
                 callback: Callable[[int, list[StateMessage]], None],
                 keep: Callable[[int, int], bool] | None) -> None:
        got = self._tick_states(key, payload, keep)
        if got is not None:
            self._call(callback, *got)

    def _on_alive(self, key: str, alive: bool, callback: Callable[[int, bool], None]) -> None:
        if self._closed:
            return
        drone_id = _id_from_key(key)
        if drone_id is None:
            self._count("malformed")
            return
        self._call(callback, drone_id, alive)

    def _track_alive(self, drone_id: int, alive: bool) -> None:
        with self._alive_changed:
            if alive:
                self._alive.add(drone_id)
            else:
                self._alive.discard(drone_id)
            self._alive_changed.notify_all()

    # outbound ------------------------------------------------------------------------
    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("bus is closed")

    def _check_outgoing(self, msg: StateMessage | ControlMessage | SteerMessage | GateMessage
                        | LinkReport,
                        ) -> None:
        self._check_open()
        if msg.run_id != self.run_id:
            raise ValueError(f"message of run {msg.run_id!r} published on run {self.run_id!r}")

    # liveliness view -----------------------------------------------------------------
    def alive_ids(self) -> set[int]:
        """The ids whose tokens are alive, as this bus sees them now (a copy)."""
        with self._alive_changed:
            return set(self._alive)

    def wait_alive(self, ids: Iterable[int], timeout_s: float) -> set[int]:
        """Block until every id in ``ids`` is alive, or ``timeout_s`` [s] passed.

        Returns:
            The ids still missing (empty on success).
        """
        wanted = set(ids)
        deadline = time.monotonic() + timeout_s
        with self._alive_changed:
            while True:
                missing = wanted - self._alive
                left = deadline - time.monotonic()
                if not missing or left <= 0:
                    return missing
                self._alive_changed.wait(left)

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:  # pragma: no cover - overridden
        raise NotImplementedError
