"""The message bus between drone processes: Zenoh sessions, keys, liveliness.

This is the only module of the project that imports :mod:`zenoh`. The rest of the code
programs against the :class:`Bus` protocol, implemented twice:

* :class:`ZenohBus`: one Zenoh session per bus (peer mode on loopback by default).
* :class:`InProcessBus`: buses made by one :class:`InProcessHub` deliver to each other
  synchronously, through the same encode/decode/filter code, for unit tests of drone
  logic without sockets.

Keys (``<run>`` is a run id, ``[A-Za-z0-9_-]{1,32}``)::

    swarm/<run>/drone/<id>/state[/to_<ids>_]
                                    StateMessage, every tick; ``to_1_4_`` addresses it
                                    to drones 1 and 4, which subscribe only to what is
                                    addressed to them (neighbours' traffic only)
    swarm/<run>/drone/<id>/monitor  the same messages, at most MONITOR_HZ (the launcher's)
    swarm/<run>/tick                the star coordinator's combined tick messages
    swarm/<run>/ctl                 ControlMessage
    swarm/<run>/alive/<id>          liveliness token of a running drone

Delivery rules, common to both buses: a bus never receives what it published itself
(Zenoh: ``allowed_origin=Locality.REMOTE``, so another process, a viewer or a recorder,
still receives everything); payloads that do not decode, carry another schema version,
another run id, or a drone id that disagrees with their key are counted in
:attr:`Bus.stats` and dropped, never raised; an exception raised by a user callback is
logged and counted (``callback_errors``) and does not stop delivery.

Zenoh facts this module relies on (eclipse-zenoh 1.x, see ``notes/zenoh.md``): the
default config listens on all interfaces and scouts by UDP multicast, so
:func:`zenoh_config` always sets explicit listen endpoints and turns multicast off;
gossip scouting stays on, so peers that connect to one hub find each other. A message
published before a remote subscriber is known is lost (no history): a lock-step
protocol must resend while it waits.
"""

from __future__ import annotations

import argparse
import atexit
import functools
import hashlib
import json
import logging
import os
import queue
import socket
import threading
import time
import weakref
from collections.abc import Callable, Iterable
from dataclasses import dataclass, fields
from typing import Any, NamedTuple, Protocol, runtime_checkable

# Zenoh's runtime starts a thread pool per role (rx, tx, net, acceptor, app): some 15
# threads a process. Every role runs on one app thread instead, unless the user
# configured the runtime: fewer threads to wake, about 10 % more lock-step ticks per
# second with 12 drone processes on 2 cores (bench/distributed.py). Read when the first
# session opens.
os.environ.setdefault("ZENOH_RUNTIME", "(app: (worker_threads: 1), acc: (handover: app), "
                      "net: (handover: app), rx: (handover: app), tx: (handover: app))")

import zenoh

from swarm.messages import (
    MAX_DRONE_ID,
    ControlMessage,
    MessageError,
    SchemaVersionError,
    StateHead,
    StateMessage,
    decode_control,
    decode_state,
    encode_control,
    encode_state,
    join_tick,
    peek_state,
    split_tick,
    validate_run_id,
)

__all__ = [
    "MODES",
    "MONITOR_HZ",
    "Bus",
    "BusStats",
    "Endpoints",
    "Feed",
    "Gathered",
    "IdInUseError",
    "InProcessBus",
    "InProcessHub",
    "QueueFeed",
    "Received",
    "StateInbox",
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
    "state_key",
    "state_pattern",
    "tick_key",
    "zenoh_config",
]

log = logging.getLogger(__name__)

MODES = ("peer", "client", "router")
DEFAULT_PEER_LISTEN = "tcp/127.0.0.1:0"
"""A peer given no listen endpoint listens here: loopback, a port the OS picks."""
DEFAULT_ROUTER_LISTEN = "tcp/127.0.0.1:7447"
"""A router given no listen endpoint listens on Zenoh's usual port, loopback only."""
MONITOR_HZ = 60.0
"""A drone puts at most this many states a second on its monitor key (and always its
last): enough for a watcher's progress and stall checks, whatever the lock-step speed."""


class IdInUseError(RuntimeError):
    """A liveliness token for this drone id is already alive in this run."""


# --------------------------------------------------------------------------- endpoints


@dataclass(frozen=True)
class Endpoints:
    """Where a session listens and what it connects to.

    Endpoints are Zenoh locators, ``<protocol>/<address>``, e.g. ``tcp/127.0.0.1:7447``.
    """

    listen: tuple[str, ...] = ()
    """Listen endpoints; empty means loopback only (see :func:`zenoh_config`)."""
    connect: tuple[str, ...] = ()
    """Endpoints to connect to (a hub peer or a router)."""
    config_path: str | None = None
    """A Zenoh JSON5 config file, applied first; the fields here override it."""
    mode: str | None = None
    """``"peer"``, ``"client"`` or ``"router"``; None: the file's mode, else peer."""
    lease_ms: int | None = None
    """``transport/link/tx/lease`` [ms]: how soon a hung (not dead) peer is declared
    gone; Zenoh's default is 10000. A killed process is seen at once (socket closed)."""

    def __post_init__(self) -> None:
        for name in ("listen", "connect"):
            value = getattr(self, name)
            value = (value,) if isinstance(value, str) else tuple(value)
            for ep in value:
                if not isinstance(ep, str) or "/" not in ep:
                    raise ValueError(
                        f"{name}: endpoints look like 'tcp/127.0.0.1:7447', got {ep!r}"
                    )
            object.__setattr__(self, name, value)
        if self.mode is not None and self.mode not in MODES:
            raise ValueError(f"mode: expected one of {MODES}, got {self.mode!r}")
        if self.lease_ms is not None and (
            isinstance(self.lease_ms, bool)
            or not isinstance(self.lease_ms, int)
            or self.lease_ms <= 0
        ):
            raise ValueError(f"lease_ms: expected a positive int, got {self.lease_ms!r}")


def free_tcp_endpoint(host: str = "127.0.0.1") -> str:
    """A TCP endpoint on a port that is free now.

    The port is found by binding port 0 and closing the socket, so another process may
    take it before Zenoh binds it (rare; retry on failure).

    Args:
        host: the interface address.

    Returns:
        ``"tcp/<host>:<port>"``.
    """
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        port = s.getsockname()[1]
    return f"tcp/{host}:{port}"


def _insert(config: zenoh.Config, key: str, value: object) -> None:
    try:
        config.insert_json5(key, json.dumps(value))
    except zenoh.ZError as exc:
        raise ValueError(f"zenoh config {key} = {value!r}: {exc}") from None


def zenoh_config(endpoints: Endpoints = Endpoints()) -> zenoh.Config:
    """Build a Zenoh config that never listens beyond what was asked.

    Order: the config file (if any), then ``mode``, listen and connect endpoints,
    lease, and multicast scouting off (always). Listen endpoints: the given ones;
    if none are given and the file sets none, a peer listens on
    ``tcp/127.0.0.1:0`` (loopback, any port: other peers learn it by gossip through the
    hub they share), a router on ``tcp/127.0.0.1:7447``, and a client on nothing.

    Args:
        endpoints: where to listen and connect.

    Returns:
        A config for :func:`zenoh.open`.

    Raises:
        ValueError: an unreadable config file or an endpoint Zenoh rejects.
    """
    if endpoints.config_path is not None:
        try:
            config = zenoh.Config.from_file(endpoints.config_path)
        except zenoh.ZError as exc:
            raise ValueError(f"{endpoints.config_path}: {exc}") from None
    else:
        config = zenoh.Config()
    if endpoints.mode is not None:
        _insert(config, "mode", endpoints.mode)
    mode = json.loads(config.get_json("mode")) or "peer"
    if endpoints.listen:
        _insert(config, "listen/endpoints", list(endpoints.listen))
    elif config.get_json("listen/endpoints") == zenoh.Config().get_json("listen/endpoints"):
        # Zenoh's default: {"router": ["tcp/[::]:7447"], "peer": ["tcp/[::]:0"]}, all
        # interfaces. Never keep it unless the user wrote it.
        default = {"peer": [DEFAULT_PEER_LISTEN], "router": [DEFAULT_ROUTER_LISTEN]}
        _insert(config, "listen/endpoints", default.get(mode, []))
    if endpoints.connect:
        _insert(config, "connect/endpoints", list(endpoints.connect))
    if endpoints.lease_ms is not None:
        _insert(config, "transport/link/tx/lease", endpoints.lease_ms)
    _insert(config, "scouting/multicast/enabled", False)
    return config


def add_endpoint_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the shared ``--listen/--connect/--config/--mode/--lease-ms`` flags.

    Args:
        parser: the command's parser (or an argument group's parent parser).
    """
    group = parser.add_argument_group("zenoh transport")
    group.add_argument(
        "--listen",
        "-l",
        action="append",
        metavar="ENDPOINT",
        default=None,
        help="listen endpoint, e.g. tcp/127.0.0.1:7447 (repeatable; default: loopback only)",
    )
    group.add_argument(
        "--connect",
        "-e",
        action="append",
        metavar="ENDPOINT",
        default=None,
        help="endpoint to connect to, e.g. tcp/192.168.1.10:7447 (repeatable)",
    )
    group.add_argument(
        "--config",
        dest="zenoh_config",
        metavar="PATH",
        default=None,
        help="zenoh JSON5 config file, applied before the flags above",
    )
    group.add_argument(
        "--mode", choices=MODES, default=None, help="zenoh session mode (default: peer)"
    )
    group.add_argument(
        "--lease-ms",
        type=int,
        default=None,
        metavar="MS",
        help="declare a silent peer gone after MS milliseconds (zenoh default 10000)",
    )


def endpoints_from_args(ns: argparse.Namespace) -> Endpoints:
    """The :class:`Endpoints` of flags added by :func:`add_endpoint_arguments`."""
    return Endpoints(
        listen=tuple(ns.listen or ()),
        connect=tuple(ns.connect or ()),
        config_path=ns.zenoh_config,
        mode=ns.mode,
        lease_ms=ns.lease_ms,
    )


# --------------------------------------------------------------------------------- keys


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


def logs_key(run_id: str, drone_id: int) -> str:
    """``swarm/<run>/drone/<id>/logs``: where a drone that flew on another machine serves
    its log files once its run is over (:meth:`ZenohBus.serve_files`)."""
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


def control_key(run_id: str) -> str:
    """``swarm/<run>/ctl``: the run's control channel."""
    return f"swarm/{validate_run_id(run_id)}/ctl"


def _id_from_key(key: str) -> int | None:
    """The drone id in ``swarm/<run>/drone/<id>/state`` or ``swarm/<run>/alive/<id>``."""
    chunks = key.split("/")
    if len(chunks) < 4 or not (chunks[3].isascii() and chunks[3].isdigit()):
        return None
    value = int(chunks[3])
    return value if value <= MAX_DRONE_ID else None


# ---------------------------------------------------------------------------- the bus


@dataclass(frozen=True)
class BusStats:
    """Counters of one bus (a snapshot)."""

    sent: int = 0
    """Messages published (state and control; not :meth:`publish_raw`)."""
    received: int = 0
    """Valid messages handed to a callback."""
    malformed: int = 0
    """Payloads that did not decode, or whose drone id disagrees with their key."""
    foreign_run: int = 0
    """Valid messages of another run id (on this run's keys)."""
    wrong_version: int = 0
    """Payloads with another schema version."""
    callback_errors: int = 0
    """Exceptions raised by user callbacks (logged, then ignored)."""


@runtime_checkable
class Bus(Protocol):
    """What drone processes, the launcher and the viewer program against."""

    run_id: str

    @property
    def stats(self) -> BusStats:
        """A snapshot of the counters."""
        ...

    def publish_state(self, msg: StateMessage, to: Iterable[int] | None = None) -> None:
        """Publish a state on ``state_key(run, msg.drone_id, to)``."""
        ...

    def subscribe_states(self, callback: Callable[[StateMessage], None]) -> None:
        """Call ``callback`` for every valid state of the run not published by this bus.

        The callback runs on a transport thread (or, in-process, in the publisher's).
        """
        ...

    def publish_monitor(self, msg: StateMessage) -> None:
        """Publish a state on ``monitor_key(run, msg.drone_id)``."""
        ...

    def subscribe_monitor(self, callback: Callable[[StateMessage], None]) -> None:
        """As :meth:`subscribe_states`, for the monitor keys."""
        ...

    def publish_control(self, msg: ControlMessage) -> None:
        """Publish a control message on ``control_key(run)``."""
        ...

    def subscribe_control(self, callback: Callable[[ControlMessage], None]) -> None:
        """Call ``callback`` for every valid control message not published by this bus."""
        ...

    def declare_alive(self, drone_id: int) -> None:
        """Hold the liveliness token of ``drone_id`` until :meth:`close`.

        Raises:
            IdInUseError: a token for that id is already alive in this run.
        """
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

    def close(self) -> None:
        """Release everything; idempotent."""
        ...

    def __enter__(self) -> Bus: ...

    def __exit__(self, *exc: object) -> None: ...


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

    def _tick_states(self, payload: bytes, keep: Callable[[int, int], bool] | None
                     ) -> tuple[int, list[StateMessage]] | None:
        """The tick and the kept states of a combined tick message, or None (counted)."""
        got = self._decode(payload, split_tick)
        if got is None:
            return None
        self._count("received")
        return got[1], [decode_state(e.payload) for e in got[2]
                        if keep is None or keep(e.drone_id, e.flags)]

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

    def _on_tick(self, payload: bytes, callback: Callable[[int, list[StateMessage]], None],
                 keep: Callable[[int, int], bool] | None) -> None:
        got = self._tick_states(payload, keep)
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
    def _check_outgoing(self, msg: StateMessage | ControlMessage) -> None:
        if self._closed:
            raise RuntimeError("bus is closed")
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

    def __enter__(self) -> _BusCore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:  # pragma: no cover - overridden
        raise NotImplementedError


# ------------------------------------------------------------------------------- Zenoh


def _close_at_exit(bus: ZenohBus) -> None:
    """Close ``bus`` when the interpreter exits, if it is still open then.

    zenoh-python runs each Python callback on a non-daemon thread that ends only when its
    session closes, and the interpreter joins non-daemon threads before ``atexit``
    handlers run: a process that forgets ``close()`` would hang at exit. The hook goes in
    :func:`threading._register_atexit`, which runs before that join (as
    ``concurrent.futures`` does); ``atexit`` is the fallback.
    """
    ref = weakref.ref(bus)

    def hook() -> None:
        alive = ref()
        if alive is not None:
            alive.close()

    register = getattr(threading, "_register_atexit", atexit.register)
    try:
        register(hook)
    except RuntimeError:  # interpreter already shutting down
        pass


_ALARM_S = 0.01  # how often the alarm thread checks the feeds' timeouts [s]
_WAKE = b"swarm-wake:"  # a wake-up sample's payload: this, then 8 random bytes


class _ChannelFeed:
    """One Zenoh subscription read on the reader's own thread (a :class:`Feed`).

    A callback subscriber hands every sample from Zenoh's thread to a Python thread,
    which then wakes the reader: two thread switches a message. Here the reader blocks
    in the channel's ``recv`` itself: 1.3 to 1.6 times the lock-step ticks per second
    with 3 drone processes on 2 cores, measured against a callback feed. A ring channel
    drops its oldest sample when full rather than block Zenoh. The receive has no
    timeout, so :meth:`wake` puts a sample on a key the subscription matches,
    session-local (the subscription accepts local samples; the bus's publishers send
    only to remote sessions), and the bus's alarm thread calls it at the reader's
    deadline.
    """

    def __init__(self, session: zenoh.Session, key: str, wake_key: str,
                 states_of: Callable[[str, bytes], list[StateMessage]],
                 local_tokens: set[bytes], capacity: int = 4096) -> None:
        self._session = session
        self._states_of = states_of
        self._wake_key = wake_key  # a key that ``key`` matches
        self._token = _WAKE + os.urandom(8)
        self._local_tokens = local_tokens  # the wake tokens of every feed of this session
        local_tokens.add(self._token)
        self.subscriber = session.declare_subscriber(key, zenoh.handlers.RingChannel(capacity))
        self.deadline: float | None = None
        """When the alarm thread should wake the reader (monotonic), while it waits."""

    def wake(self) -> None:
        """End the reader's wait now (any thread)."""
        try:
            self._session.put(self._wake_key, self._token,
                              allowed_destination=zenoh.Locality.SESSION_LOCAL)
        except zenoh.ZError:  # the session is closed: nobody waits any more
            pass

    def get(self, timeout_s: float) -> tuple[list[tuple[StateMessage, float]], bool]:
        """What arrived (with when it was taken), and whether a wake came: blocks up to
        ``timeout_s`` for the first sample (0: no wait), then takes all queued."""
        sub, got, woken = self.subscriber, [], False
        try:
            if timeout_s > 0:
                self.deadline = time.monotonic() + timeout_s
                try:
                    sample = sub.recv()
                finally:
                    self.deadline = None
            else:
                sample = sub.try_recv()
            while sample is not None:
                payload = sample.payload.to_bytes()
                if payload in self._local_tokens:
                    woken = woken or payload == self._token  # (another feed's: ignored)
                else:
                    now = time.monotonic()
                    got += [(m, now) for m in self._states_of(str(sample.key_expr), payload)]
                sample = sub.try_recv()
        except zenoh.ZError:  # undeclared: the bus closed
            woken = True
        return got, woken


class ZenohBus(_BusCore):
    """A :class:`Bus` over its own Zenoh session.

    Publishers are declared once per key, ``express=True`` (no batching: latency first)
    with ``CongestionControl.BLOCK`` (the default DROP lost messages under load).

    Args:
        run_id: the run this bus belongs to.
        endpoints: where its session listens and connects (see :func:`zenoh_config`).

    Raises:
        ValueError: a bad run id, config file or endpoint.
        ConnectionError: Zenoh could not open the session (e.g. a client with no router).
    """

    def __init__(self, run_id: str, endpoints: Endpoints = Endpoints()) -> None:
        super().__init__(run_id)
        self.endpoints = endpoints
        self._lock = threading.Lock()
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._subscribers: list[zenoh.Subscriber] = []
        self._tokens: dict[int, zenoh.LivelinessToken] = {}
        self._feeds: list[_ChannelFeed] = []
        self._wake_tokens: set[bytes] = set()
        self._alarm: threading.Thread | None = None
        config = zenoh_config(endpoints)
        try:
            self._session = zenoh.open(config)
        except zenoh.ZError as exc:
            raise ConnectionError(f"could not open a zenoh session ({endpoints}): {exc}") from None
        _close_at_exit(self)
        try:
            # The liveliness view behind alive_ids() / wait_alive().
            self._subscribers.append(
                self._session.liveliness().declare_subscriber(
                    alive_pattern(run_id),
                    lambda s: self._on_alive(
                        str(s.key_expr), s.kind == zenoh.SampleKind.PUT, self._track_alive
                    ),
                    history=True,
                )
            )
        except BaseException:
            self.close()
            raise

    @property
    def zid(self) -> str:
        """The session's Zenoh id (hex)."""
        return str(self._session.zid())

    def _publisher(self, key: str) -> zenoh.Publisher:
        pub = self._publishers.get(key)
        if pub is None:
            with self._lock:
                pub = self._publishers.get(key)
                if pub is None:
                    pub = self._session.declare_publisher(
                        key, express=True, congestion_control=zenoh.CongestionControl.BLOCK,
                        allowed_destination=zenoh.Locality.REMOTE,  # (our feeds take ANY)
                    )
                    self._publishers[key] = pub
        return pub

    def publish_state(self, msg: StateMessage, to: Iterable[int] | None = None) -> None:
        """Publish ``msg`` on ``state_key(run, msg.drone_id, to)``: to every state
        subscriber of the run, and to the drones ``to`` (see :meth:`state_feed`).

        Raises:
            ValueError: ``msg`` belongs to another run.
            RuntimeError: the bus is closed.
        """
        self._check_outgoing(msg)
        self._put(state_key(self.run_id, msg.drone_id, to), encode_state(msg))

    def publish_monitor(self, msg: StateMessage) -> None:
        """As :meth:`publish_state`, on ``monitor_key(run, msg.drone_id)``."""
        self._check_outgoing(msg)
        self._put(monitor_key(self.run_id, msg.drone_id), encode_state(msg))

    def _put(self, key: str, payload: bytes) -> None:
        self._publisher(key).put(payload)
        self._count("sent")

    def publish_control(self, msg: ControlMessage) -> None:
        """Publish ``msg`` on ``control_key(run)``.

        Raises:
            ValueError: ``msg`` belongs to another run.
            RuntimeError: the bus is closed.
        """
        self._check_outgoing(msg)
        self._put(control_key(self.run_id), encode_control(msg))

    def publish_raw(self, key: str, payload: bytes) -> None:
        """Put arbitrary bytes on any key (fault injection, tests); not counted."""
        if self._closed:
            raise RuntimeError("bus is closed")
        self._session.put(
            key, payload, express=True, congestion_control=zenoh.CongestionControl.BLOCK
        )

    def _declare_subscriber(self, key: str, handler: Callable[[zenoh.Sample], None]) -> None:
        if self._closed:
            raise RuntimeError("bus is closed")
        sub = self._session.declare_subscriber(key, handler, allowed_origin=zenoh.Locality.REMOTE)
        with self._lock:
            self._subscribers.append(sub)

    def subscribe_states(self, callback: Callable[[StateMessage], None],
                         sender: int | None = None) -> None:
        """Call ``callback`` (on a Zenoh thread) for every valid state of the run from
        another session (or only for drone ``sender``'s), however addressed."""
        self._declare_subscriber(
            state_pattern(self.run_id, sender),
            lambda s: self._on_state(str(s.key_expr), s.payload.to_bytes(), callback),
        )

    def subscribe_state_payloads(self, callback: Callable[[StateHead, bytes], None]) -> None:
        """As :meth:`subscribe_states` for a relay: ``callback(head, payload)`` gets the
        scalars of each valid state and its payload as it came, arrays not decoded."""
        self._declare_subscriber(
            state_pattern(self.run_id),
            lambda s: self._on_state_payload(str(s.key_expr), s.payload.to_bytes(), callback),
        )

    def publish_tick(self, tick: int, payloads: list[bytes]) -> None:
        """Publish one tick's states of several drones as one message (star topology).

        Args:
            tick: the communication tick.
            payloads: the states' payloads as :meth:`subscribe_state_payloads` gave them
                (each a valid state of this run and tick; receivers check again).
        """
        if self._closed:
            raise RuntimeError("bus is closed")
        self._put(tick_key(self.run_id), join_tick(self.run_id, tick, payloads))

    def subscribe_ticks(self, callback: Callable[[int, list[StateMessage]], None],
                        keep: Callable[[int, int], bool] | None = None) -> None:
        """Call ``callback(tick, states)`` (on a Zenoh thread) for every valid combined
        tick message of the run; bad payloads are counted and dropped.

        Args:
            callback: gets the tick and its decoded states.
            keep: ``keep(drone_id, flags)`` says which states to decode (None: all);
                every state is checked either way.
        """
        self._declare_subscriber(
            tick_key(self.run_id),
            lambda s: self._on_tick(s.payload.to_bytes(), callback, keep))

    def state_feed(self, for_id: int | None = None) -> Feed:
        """The run's states from other sessions, for a :class:`StateInbox` whose thread
        takes them straight from Zenoh: no callback thread between (see
        :class:`_ChannelFeed`). Bad payloads are counted and dropped as for
        :meth:`subscribe_states`.

        Args:
            for_id: only the states addressed to this drone (``publish_state(.., to)``);
                None: every state.
        """
        if for_id is None:
            key, wake = state_pattern(self.run_id), state_key(self.run_id, 0)
        else:
            key, wake = (addressed_pattern(self.run_id, for_id),
                         state_key(self.run_id, 0, to=(for_id,)))
        return self._feed(key, wake, lambda key, payload: (
            [] if (m := self._state_of(key, payload)) is None else [m]))

    def tick_feed(self, keep: Callable[[int, int], bool] | None = None) -> Feed:
        """As :meth:`state_feed`, for the star's combined tick messages; ``keep`` as for
        :meth:`subscribe_ticks` (called on the reader's thread)."""
        return self._feed(tick_key(self.run_id), tick_key(self.run_id), lambda _key, payload: (
            [] if (got := self._tick_states(payload, keep)) is None else got[1]))

    def _feed(self, key: str, wake_key: str,
              states_of: Callable[[str, bytes], list[StateMessage]]) -> _ChannelFeed:
        if self._closed:
            raise RuntimeError("bus is closed")
        feed = _ChannelFeed(self._session, key, wake_key, states_of, self._wake_tokens)
        with self._lock:
            self._feeds.append(feed)
            self._subscribers.append(feed.subscriber)
            if self._alarm is None:
                self._alarm = threading.Thread(target=self._ring_alarms, daemon=True,
                                               name="swarm-feed-alarm")
                self._alarm.start()
        return feed

    def _ring_alarms(self) -> None:
        """Wake each feed whose reader waits past its timeout (Zenoh's blocking receive
        has none). Polls: the timeouts it serves (re-sends, stalls) are tens of ms."""
        while not self._closed:
            time.sleep(_ALARM_S)
            now = time.monotonic()
            for feed in list(self._feeds):
                due = feed.deadline
                if due is not None and now >= due:
                    feed.deadline = None
                    feed.wake()

    def subscribe_monitor(self, callback: Callable[[StateMessage], None]) -> None:
        """Call ``callback`` (on a Zenoh thread) for every valid state on the run's
        monitor keys from another session."""
        self._declare_subscriber(
            monitor_pattern(self.run_id),
            lambda s: self._on_state(str(s.key_expr), s.payload.to_bytes(), callback),
        )

    def subscribe_control(self, callback: Callable[[ControlMessage], None]) -> None:
        """Call ``callback`` (on a Zenoh thread) for every valid control message from
        another session."""
        self._declare_subscriber(
            control_key(self.run_id), lambda s: self._on_control(s.payload.to_bytes(), callback)
        )

    def declare_alive(self, drone_id: int, timeout_s: float = 1.0) -> None:
        """Declare the liveliness token ``alive_key(run, drone_id)``.

        Once the session has a link (if it connects anywhere), a liveliness query and the
        liveliness history (for ``timeout_s`` [s]) check that no token of that
        id is alive. Race window: two buses that declare the same id before either's
        token has reached the other both succeed (propagation takes about a millisecond
        on loopback, longer just after the session opened); after that Zenoh keeps one
        entry per key, and the first holder to leave makes watchers see the id gone.

        Raises:
            IdInUseError: a token for that id is alive (here or elsewhere in the run).
            RuntimeError: the bus is closed.
        """
        if self._closed:
            raise RuntimeError("bus is closed")
        key = alive_key(self.run_id, drone_id)
        if drone_id in self._tokens:
            raise IdInUseError(f"drone {drone_id} is already declared alive by this bus")
        # A session that was told to connect may open before its link is up; the tokens
        # that already exist reach it only through that link, so the wait for them
        # starts when the link is there.
        link_deadline = time.monotonic() + max(timeout_s, 5.0)
        while (self.endpoints.connect and time.monotonic() < link_deadline
               and not (self._session.info.peers_zid() or self._session.info.routers_zid())):
            time.sleep(0.01)
        deadline = time.monotonic() + timeout_s
        replies = self._session.liveliness().get(key, timeout=timeout_s)
        taken = any(r.ok is not None for r in replies)
        # The history of the liveliness subscriber can arrive after the query's answer.
        while not taken and time.monotonic() < deadline:
            taken = drone_id in self.alive_ids()
            time.sleep(0.01)
        if taken or drone_id in self.alive_ids():
            raise IdInUseError(
                f"drone {drone_id} already has a live token in run {self.run_id!r} ({key})"
            )
        with self._lock:
            self._tokens[drone_id] = self._session.liveliness().declare_token(key)

    def watch_alive(self, callback: Callable[[int, bool], None]) -> None:
        """Call ``callback(drone_id, alive)`` (on a Zenoh thread) on every join and leave,
        starting with the tokens alive now."""
        if self._closed:
            raise RuntimeError("bus is closed")
        sub = self._session.liveliness().declare_subscriber(
            alive_pattern(self.run_id),
            lambda s: self._on_alive(str(s.key_expr), s.kind == zenoh.SampleKind.PUT, callback),
            history=True,
        )
        with self._lock:
            self._subscribers.append(sub)

    def serve_files(self, key: str, files: dict[str, bytes],
                    on_bye: Callable[[], None]) -> None:
        """Answer queries on ``key/**`` (Zenoh thread): ``key/index`` with a JSON object
        ``{name: {"sha256", "bytes"}}``, ``key/file/<name>`` with that file's bytes, and
        ``key/bye`` (the fetcher has all it needs) by calling ``on_bye``."""
        if self._closed:
            raise RuntimeError("bus is closed")
        index = json.dumps({n: {"sha256": hashlib.sha256(b).hexdigest(), "bytes": len(b)}
                            for n, b in files.items()}).encode()

        def answer(query: zenoh.Query) -> None:
            what = str(query.key_expr)[len(key) + 1:]
            if what == "index":
                query.reply(f"{key}/index", index)
            elif what == "bye":
                query.reply(f"{key}/bye", b"")
                on_bye()
            elif what.startswith("file/") and what[5:] in files:
                query.reply(f"{key}/{what}", files[what[5:]])

        q = self._session.declare_queryable(f"{key}/**", answer)
        with self._lock:
            self._subscribers.append(q)

    def fetch(self, key: str, timeout_s: float) -> bytes | None:
        """The first answer to a query on ``key`` within ``timeout_s`` [s], or None."""
        if self._closed:
            raise RuntimeError("bus is closed")
        for reply in self._session.get(key, timeout=timeout_s):
            if reply.ok is not None:
                return reply.ok.payload.to_bytes()
        return None

    def close(self) -> None:
        """Undeclare everything and close the session (its tokens vanish); idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        try:
            self._session.close()
        except zenoh.ZError:  # pragma: no cover - already closed by Zenoh
            log.debug("zenoh session close failed", exc_info=True)
        self._publishers.clear()
        self._subscribers.clear()
        self._tokens.clear()


# --------------------------------------------------------------------------- in-process


def _key_matches(pattern: str, key: str) -> bool:
    """Zenoh-style match where ``*`` stands for exactly one non-empty chunk and a final
    ``**`` for any number of chunks."""
    p_chunks = pattern.split("/")
    k_chunks = key.split("/")
    if p_chunks[-1] == "**":
        p_chunks = p_chunks[:-1]
        k_chunks = k_chunks[:len(p_chunks)]
    return len(p_chunks) == len(k_chunks) and all(
        p == k or (p == "*" and k != "") for p, k in zip(p_chunks, k_chunks, strict=True)
    )


class InProcessHub:
    """A loopback "network" for :class:`InProcessBus` objects in one process.

    Delivery is synchronous: a publish returns after every matching subscriber's
    callback has run, in the publisher's thread, outside any hub lock (callbacks may
    publish).
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._subs: list[tuple[str, InProcessBus, Callable[[str, bytes], None]]] = []
        self._watchers: list[tuple[str, InProcessBus, Callable[[str, bool], None]]] = []
        self._tokens: dict[str, InProcessBus] = {}

    def bus(self, run_id: str) -> InProcessBus:
        """A new bus of run ``run_id`` on this hub."""
        return InProcessBus(self, run_id)

    def _put(self, sender: InProcessBus, key: str, payload: bytes) -> None:
        with self._lock:
            targets = [
                fn for pat, bus, fn in self._subs if bus is not sender and _key_matches(pat, key)
            ]
        for fn in targets:
            fn(key, payload)

    def _subscribe(self, bus: InProcessBus, pattern: str, fn: Callable[[str, bytes], None]) -> None:
        with self._lock:
            self._subs.append((pattern, bus, fn))

    def _declare_token(self, bus: InProcessBus, key: str) -> None:
        with self._lock:
            if key in self._tokens:
                raise IdInUseError(f"{key} is already alive")
            self._tokens[key] = bus
            targets = [fn for pat, _, fn in self._watchers if _key_matches(pat, key)]
        for fn in targets:
            fn(key, True)

    def _watch(self, bus: InProcessBus, pattern: str, fn: Callable[[str, bool], None]) -> None:
        with self._lock:
            self._watchers.append((pattern, bus, fn))
            history = [k for k in self._tokens if _key_matches(pattern, k)]
        for key in history:
            fn(key, True)

    def _detach(self, bus: InProcessBus) -> None:
        with self._lock:
            self._subs = [s for s in self._subs if s[1] is not bus]
            self._watchers = [w for w in self._watchers if w[1] is not bus]
            gone = [k for k, owner in self._tokens.items() if owner is bus]
            for key in gone:
                del self._tokens[key]
            events = [
                (fn, key) for key in gone for pat, _, fn in self._watchers if _key_matches(pat, key)
            ]
        for fn, key in events:
            fn(key, False)


class InProcessBus(_BusCore):
    """A :class:`Bus` whose messages travel through an :class:`InProcessHub`.

    Payloads are encoded and decoded exactly as over Zenoh, so malformed, foreign-run
    and wrong-version payloads (injected with :meth:`publish_raw`) are counted the same
    way. Create it with :meth:`InProcessHub.bus`.
    """

    def __init__(self, hub: InProcessHub, run_id: str) -> None:
        super().__init__(run_id)
        self._hub = hub
        hub._watch(
            self,
            alive_pattern(run_id),
            lambda key, alive: self._on_alive(key, alive, self._track_alive),
        )

    def publish_state(self, msg: StateMessage, to: Iterable[int] | None = None) -> None:
        """Publish ``msg`` to the other buses of the hub (synchronously)."""
        self._check_outgoing(msg)
        payload = encode_state(msg)
        self._count("sent")
        self._hub._put(self, state_key(self.run_id, msg.drone_id, to), payload)

    def publish_monitor(self, msg: StateMessage) -> None:
        """Publish ``msg`` on its monitor key to the other buses (synchronously)."""
        self._check_outgoing(msg)
        payload = encode_state(msg)
        self._count("sent")
        self._hub._put(self, monitor_key(self.run_id, msg.drone_id), payload)

    def publish_control(self, msg: ControlMessage) -> None:
        """Publish ``msg`` to the other buses of the hub (synchronously)."""
        self._check_outgoing(msg)
        payload = encode_control(msg)
        self._count("sent")
        self._hub._put(self, control_key(self.run_id), payload)

    def publish_raw(self, key: str, payload: bytes) -> None:
        """Put arbitrary bytes on any key (fault injection, tests); not counted."""
        if self._closed:
            raise RuntimeError("bus is closed")
        self._hub._put(self, key, bytes(payload))

    def _subscribe(self, pattern: str, on_payload: Callable[[str, bytes], None]) -> None:
        if self._closed:
            raise RuntimeError("bus is closed")
        self._hub._subscribe(self, pattern, on_payload)

    def subscribe_states(self, callback: Callable[[StateMessage], None]) -> None:
        """Call ``callback`` for every valid state of the run from another bus."""
        self._subscribe(state_pattern(self.run_id),
                        lambda key, payload: self._on_state(key, payload, callback))

    def subscribe_monitor(self, callback: Callable[[StateMessage], None]) -> None:
        """Call ``callback`` for every valid state on the monitor keys from another bus."""
        self._subscribe(monitor_pattern(self.run_id),
                        lambda key, payload: self._on_state(key, payload, callback))

    def subscribe_control(self, callback: Callable[[ControlMessage], None]) -> None:
        """Call ``callback`` for every valid control message from another bus."""
        self._subscribe(control_key(self.run_id),
                        lambda _key, payload: self._on_control(payload, callback))

    def declare_alive(self, drone_id: int) -> None:
        """Hold the token ``alive_key(run, drone_id)`` until :meth:`close` (no race here).

        Raises:
            IdInUseError: a bus of the hub already holds it.
        """
        if self._closed:
            raise RuntimeError("bus is closed")
        self._hub._declare_token(self, alive_key(self.run_id, drone_id))

    def watch_alive(self, callback: Callable[[int, bool], None]) -> None:
        """Call ``callback(drone_id, alive)`` on joins and leaves, alive tokens first."""
        if self._closed:
            raise RuntimeError("bus is closed")
        self._hub._watch(
            self,
            alive_pattern(self.run_id),
            lambda key, alive: self._on_alive(key, alive, callback),
        )

    def close(self) -> None:
        """Leave the hub: tokens vanish (watchers see them go); idempotent."""
        if self._closed:
            return
        self._closed = True
        self._hub._detach(self)


# ------------------------------------------------------------------------------ inbox


class Gathered(NamedTuple):
    """The result of :meth:`StateInbox.wait_for`."""

    messages: dict[int, StateMessage]
    """Drone id -> its message of the tick, for the ids that arrived."""
    missing: frozenset[int]
    """The ids whose message had not arrived by the deadline (empty on success)."""


class Received(NamedTuple):
    """The newest message of one drone, as :meth:`StateInbox.latest` returns it."""

    msg: StateMessage
    received_at: float
    """``time.monotonic()`` when it arrived [s]."""


class Feed(Protocol):
    """Where a :class:`StateInbox` takes its states from."""

    def get(self, timeout_s: float) -> tuple[list[tuple[StateMessage, float]], bool]:
        """The states that arrived (each with ``time.monotonic()`` of its arrival) and
        whether :meth:`wake` was called: waits up to about ``timeout_s`` [s] for the
        first (0: not at all), then takes every one queued. Reader's thread only."""
        ...

    def wake(self) -> None:
        """Make a :meth:`get` in progress (or the next one) return (any thread)."""
        ...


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


class StateInbox:
    """Neighbours' states, buffered by tick for lock-step.

    It takes them from a :class:`Feed`: a bus's own (``ZenohBus.state_feed()``, read on
    this thread), or by default a :class:`QueueFeed` that :meth:`put` fills from any
    thread. Everything else runs on the one thread that reads it (the drone's loop),
    which files the states as it waits. Lock-step mode calls :meth:`wait_for` once per
    tick k; that drops every message of a tick below k, and later ones below k are
    dropped as they are filed, so memory is bounded by the ticks the other drones are
    ahead. Real-time mode reads :meth:`latest`.

    Args:
        ids: if given, only these drones' messages are kept (the neighbours).
        feed: where the states come from (default: a new :class:`QueueFeed`).
    """

    def __init__(self, ids: Iterable[int] | None = None, feed: Feed | None = None) -> None:
        self._ids = None if ids is None else frozenset(ids)
        self._feed = QueueFeed() if feed is None else feed
        self._by_tick: dict[int, dict[int, StateMessage]] = {}
        self._latest: dict[int, Received] = {}
        self._floor = 0
        self.dropped_stale = 0
        """Messages that came too late to be of use: for a tick already passed, and not
        their sender's newest (that one still tells how far the sender is)."""

    def put(self, msg: StateMessage) -> None:
        """Queue ``msg`` (any thread; only with the default :class:`QueueFeed`). When
        filed, a repeat of the same drone and tick replaces the earlier one."""
        if not isinstance(self._feed, QueueFeed):
            raise TypeError("put() feeds the default QueueFeed; this inbox reads its own")
        self._feed.put(msg)

    def wake(self) -> None:
        """Make a :meth:`wait_for` in progress return now (any thread): an event needs
        the reader's attention."""
        self._feed.wake()

    def _file(self, msg: StateMessage, received_at: float) -> None:
        if self._ids is not None and msg.drone_id not in self._ids:
            return
        prev = self._latest.get(msg.drone_id)
        newest = prev is None or msg.tick > prev.msg.tick
        if newest:
            self._latest[msg.drone_id] = Received(msg, received_at)
        if msg.tick < self._floor:
            self.dropped_stale += not newest
            return
        self._by_tick.setdefault(msg.tick, {})[msg.drone_id] = msg

    def _take(self, timeout_s: float) -> bool:
        """File what the feed has (waiting up to ``timeout_s``); whether it was woken."""
        got, woken = self._feed.get(timeout_s)
        for msg, at in got:
            self._file(msg, at)
        return woken

    def poll(self, wait_s: float = 0.0) -> None:
        """File whatever has arrived, and what arrives in the next ``wait_s`` [s] as it
        comes (so its arrival time is when it came, not when it was read)."""
        end = time.monotonic() + wait_s
        while True:
            self._take(max(end - time.monotonic(), 0.0))
            if time.monotonic() >= end:
                return

    def wait_for(self, tick: int, ids: Iterable[int], deadline_s: float,
                 paced: Iterable[int] = (), slack: int = 0) -> Gathered:
        """Block until the tick-``tick`` message of every id in ``ids`` is in, and every
        id in ``paced`` has sent one of tick ``tick - slack`` or later; or until the
        deadline passes or :meth:`wake` is called.

        Drops all messages of ticks below ``tick`` first.

        Args:
            tick: the communication tick k.
            ids: the drones whose tick-k states are needed.
            deadline_s: how long to wait at most [s], from now.
            paced: drones that must not fall more than ``slack`` ticks behind.
            slack: how many ticks behind ``tick`` the ``paced`` drones may be.

        Returns:
            The messages of ``ids`` that arrived, and the ids (of either kind) that are
            still awaited.
        """
        wanted, paced, floor = frozenset(ids), frozenset(paced), tick - slack
        deadline = time.monotonic() + deadline_s
        self.discard_before(tick)
        while True:
            missing = self._awaited(tick, wanted, paced, floor)
            if not missing:
                break
            left = deadline - time.monotonic()
            if left <= 0 or self._take(left):
                missing = self._awaited(tick, wanted, paced, floor)
                break
        have = self._by_tick.get(tick, {})
        return Gathered({i: have[i] for i in wanted & have.keys()}, missing)

    def _awaited(self, tick: int, wanted: frozenset[int], paced: frozenset[int],
                 floor: int) -> frozenset[int]:
        missing = wanted - self._by_tick.get(tick, {}).keys()
        if paced:
            latest = self._latest
            missing |= {i for i in paced if i not in latest or latest[i].msg.tick < floor}
        return missing

    def discard_before(self, tick: int) -> None:
        """Forget every message of a tick below ``tick`` (and refuse them from now on)."""
        self.poll()
        self._floor = max(self._floor, tick)
        for k in [k for k in self._by_tick if k < self._floor]:
            del self._by_tick[k]

    def latest(self, drone_id: int) -> Received | None:
        """The newest (highest tick) message of ``drone_id`` and when it arrived."""
        self.poll()
        return self._latest.get(drone_id)

    def ticks(self) -> list[int]:
        """The ticks that have messages buffered, ascending."""
        self.poll()
        return sorted(self._by_tick)
