"""The Zenoh bus: one Zenoh session per :class:`ZenohBus`, and its config.

This is the only module of the project that imports :mod:`zenoh`; ``swarm.link.transport``
loads it on first use of :class:`ZenohBus` or :func:`zenoh_config`, so whatever needs no
network (``swarm run``, the command line's start, the in-process bus) never loads Zenoh.

Zenoh facts this module relies on (eclipse-zenoh 1.x, see ``notes/zenoh.md``): the
default config listens on all interfaces and scouts by UDP multicast, so
:func:`zenoh_config` always sets explicit listen endpoints and turns multicast off;
gossip scouting stays on, so peers that connect to one hub find each other. A message
published before a remote subscriber is known is lost (no history): a lock-step
protocol must resend while it waits (``agents.drone``).
"""

from __future__ import annotations

import atexit
import json
import logging
import os
import sys
import threading
import time
import weakref
from collections.abc import Callable, Iterable

import zenoh

from swarm.link.messages import (
    ControlMessage,
    GateMessage,
    LinkReport,
    StateHead,
    StateMessage,
    SteerMessage,
    encode_control,
    encode_gate,
    encode_report,
    encode_state,
    encode_steer,
    join_tick,
)
from swarm.link.transport.bus import (
    Feed,
    IdInUseError,
    _BusCore,
    each_state,
    file_answer,
    file_index,
)
from swarm.link.transport.config import (
    DEFAULT_PEER_LISTEN,
    DEFAULT_ROUTER_LISTEN,
    Endpoints,
    plain_listen_warning,
)
from swarm.link.transport.keys import (
    addressed_pattern,
    alive_key,
    alive_pattern,
    control_key,
    gate_key,
    monitor_key,
    monitor_pattern,
    report_key,
    report_pattern,
    shard_key,
    shard_pattern,
    state_key,
    state_pattern,
    steer_key,
    tick_key,
)
from swarm.link.transport.security import (
    access_control,
    certified_ids,
    certified_shards,
    credentials,
    named_ids,
    read_passwords,
    tls_files,
)

__all__ = ["ZenohBus", "zenoh_config"]

log = logging.getLogger(__name__)

# Zenoh's runtime starts a thread pool per role (rx, tx, net, acceptor, app): some 15
# threads a process. Every role runs on one app thread instead, unless the user
# configured the runtime: fewer threads to wake, about 10 % more lock-step ticks per
# second with 12 drone processes on 2 cores (bench/distributed.py). Zenoh reads it when
# a process's first session opens (ZenohBus sets it then, and its child processes
# inherit it). Not for a router (ZenohBus drops it, if it is this): a router forwards
# between links on that one thread, and a forward that blocks on a full queue
# (CongestionControl.BLOCK) stops the thread that would drain it until the links' lease
# runs out (a --auth launch, whose launcher is a router, stalled at its first tick).
ONE_THREAD_RUNTIME = ("(app: (worker_threads: 1), acc: (handover: app), "
                      "net: (handover: app), rx: (handover: app), tx: (handover: app))")

LOOPBACK = Endpoints()
"""The default endpoints: listen on loopback only, connect nowhere (frozen: one object
serves every default)."""


def _insert(config: zenoh.Config, key: str, value: object) -> None:
    try:
        config.insert_json5(key, json.dumps(value))
    except zenoh.ZError as exc:
        raise ValueError(f"zenoh config {key} = {value!r}: {exc}") from None


def zenoh_config(endpoints: Endpoints = LOOPBACK) -> zenoh.Config:
    """Build a Zenoh config that never listens beyond what was asked.

    Order: the config file (if any), then ``mode``, listen and connect endpoints,
    lease, and multicast scouting off (always). Listen endpoints: the given ones;
    if none are given and the file sets none, a peer listens on
    ``tcp/127.0.0.1:0`` (loopback, any port: other peers learn it by gossip through the
    hub they share), a router on ``tcp/127.0.0.1:7447``, and a client on nothing.

    With ``tls_dir`` (``swarm.link.transport.security``): ``tls/`` instead of ``tcp/``
    in those defaults, ``transport/link/tls`` with the folder's CA and the session's
    certificate and key on both sides, ``enable_mtls``, and the access control by
    common name. ``verify_name_on_connect`` is off: a peer's address is whatever gossip
    says (``127.0.0.1``, a LAN address), not a name a certificate could carry; who it
    is comes from the CA's signature and the common name the access control reads.
    With ``auth_file``: ``transport/auth/usrpwd`` with the session's user name and
    password; a session with no drone id that connects nowhere (the launcher) is a
    router, checks the file's passwords (``dictionary_file``) and carries the access
    control by user name; every other one is a client of it (unless ``mode`` says
    otherwise).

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
    elif endpoints.auth_file is not None:  # (the launcher: a session of no drone's that
        # connects nowhere)
        router = endpoints.who is None and not endpoints.connect
        _insert(config, "mode", "router" if router else "client")
    mode = json.loads(config.get_json("mode")) or "peer"
    if endpoints.listen:
        _insert(config, "listen/endpoints", list(endpoints.listen))
    elif config.get_json("listen/endpoints") == zenoh.Config().get_json("listen/endpoints"):
        # Zenoh's default: {"router": ["tcp/[::]:7447"], "peer": ["tcp/[::]:0"]}, all
        # interfaces. Never keep it unless the user wrote it.
        default = {"peer": [DEFAULT_PEER_LISTEN], "router": [DEFAULT_ROUTER_LISTEN]}
        _insert(config, "listen/endpoints", [ep.replace("tcp/", f"{endpoints.protocol}/", 1)
                                             for ep in default.get(mode, [])])
    if endpoints.connect:
        _insert(config, "connect/endpoints", list(endpoints.connect))
    if endpoints.lease_ms is not None:
        _insert(config, "transport/link/tx/lease", endpoints.lease_ms)
    _insert(config, "scouting/multicast/enabled", False)
    if endpoints.tls_dir is not None:
        ca, cert, key = (str(p.resolve()) for p in tls_files(endpoints.tls_dir,
                                                             endpoints.who))
        for name, value in (("root_ca_certificate", ca), ("listen_certificate", cert),
                            ("listen_private_key", key), ("connect_certificate", cert),
                            ("connect_private_key", key), ("enable_mtls", True),
                            ("verify_name_on_connect", False)):
            _insert(config, f"transport/link/tls/{name}", value)
        _insert(config, "access_control",
                access_control(certified_ids(endpoints.tls_dir), "cert_common_names",
                               certified_shards(endpoints.tls_dir)))
    if endpoints.auth_file is not None:
        user, password = credentials(endpoints.auth_file, endpoints.who)
        _insert(config, "transport/auth/usrpwd/user", user)
        _insert(config, "transport/auth/usrpwd/password", password)
        if mode == "router":
            ids, shards = named_ids(read_passwords(endpoints.auth_file))
            _insert(config, "transport/auth/usrpwd/dictionary_file",
                    os.path.abspath(endpoints.auth_file))
            _insert(config, "access_control", access_control(ids, "usernames", shards))
    return config


def listen_endpoints(config: zenoh.Config) -> tuple[str, ...]:
    """The endpoints a session of ``config`` listens on (Zenoh's by-mode form read too)."""
    listen = json.loads(config.get_json("listen/endpoints"))
    if isinstance(listen, dict):
        listen = listen.get(json.loads(config.get_json("mode")) or "peer", [])
    return tuple(listen or ())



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
            sample: zenoh.Sample | None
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

    def __init__(self, run_id: str, endpoints: Endpoints = LOOPBACK) -> None:
        super().__init__(run_id)
        self.endpoints = endpoints
        self._lock = threading.Lock()
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._subscribers: list[zenoh.Subscriber | zenoh.Queryable] = []
        self._handlers: dict[str, list[Callable[[str, bytes], None]]] = {}  # by key expr
        self._state_callbacks: dict[str, list[Callable[[StateMessage], None]]] = {}  # by key
        self._tokens: dict[int, zenoh.LivelinessToken] = {}
        self._feeds: list[_ChannelFeed] = []
        self._wake_tokens: set[bytes] = set()
        self._alarm: threading.Thread | None = None
        config = zenoh_config(endpoints)
        warning = plain_listen_warning(listen_endpoints(config),
                                       passwords=endpoints.auth_file is not None)
        if warning is not None:
            print(warning, file=sys.stderr, flush=True)
        if json.loads(config.get_json("mode")) != "router":
            os.environ.setdefault("ZENOH_RUNTIME", ONE_THREAD_RUNTIME)  # (see its comment)
        elif os.environ.get("ZENOH_RUNTIME") == ONE_THREAD_RUNTIME:
            del os.environ["ZENOH_RUNTIME"]  # (inherited from a process that set it above)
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
        self._check_open()
        self._session.put(
            key, payload, express=True, congestion_control=zenoh.CongestionControl.BLOCK
        )

    def _declare_subscriber(self, key: str, handler: Callable[[str, bytes], None]) -> None:
        """Call ``handler(key, payload)`` for every sample on ``key`` from another session.

        One Zenoh subscriber per key expression, whatever asks for it (the launcher and
        its live view both hear a run's states): each sample crosses into Python once,
        on one thread, and is handed to every handler in turn."""
        self._check_open()
        with self._lock:
            handlers = self._handlers.get(key)
            if handlers is not None:
                handlers.append(handler)  # (the dispatcher reads the list as it stands)
                return
            handlers = self._handlers[key] = [handler]

        def dispatch(sample: zenoh.Sample) -> None:
            key_str, payload = str(sample.key_expr), sample.payload.to_bytes()
            for h in tuple(handlers):
                h(key_str, payload)

        sub = self._session.declare_subscriber(key, dispatch,
                                               allowed_origin=zenoh.Locality.REMOTE)
        with self._lock:
            self._subscribers.append(sub)

    def _subscribe_decoded(self, key: str, callback: Callable[[StateMessage], None]) -> None:
        """``callback`` for every valid state on ``key``; the callbacks of one key share
        one decoding of each sample."""
        with self._lock:
            callbacks = self._state_callbacks.get(key)
            if callbacks is not None:
                callbacks.append(callback)
                return
            callbacks = self._state_callbacks[key] = [callback]

        def decoded(key_str: str, payload: bytes) -> None:
            msg = self._state_of(key_str, payload)
            if msg is not None:
                for cb in tuple(callbacks):
                    self._call(cb, msg)

        self._declare_subscriber(key, decoded)

    def subscribe_states(self, callback: Callable[[StateMessage], None],
                         sender: int | None = None) -> None:
        """Call ``callback`` (on a Zenoh thread) for every valid state of the run from
        another session (or only for drone ``sender``'s), however addressed."""
        self._subscribe_decoded(state_pattern(self.run_id, sender), callback)

    def subscribe_state_payloads(self, callback: Callable[[StateHead, bytes], None]) -> None:
        """As :meth:`subscribe_states` for a relay: ``callback(head, payload)`` gets the
        scalars of each valid state and its payload as it came, arrays not decoded."""
        self._declare_subscriber(
            state_pattern(self.run_id),
            lambda key, payload: self._on_state_payload(key, payload, callback),
        )

    def publish_tick(self, tick: int, payloads: list[bytes]) -> None:
        """Publish one tick's states of several drones as one message (star topology).

        Args:
            tick: the communication tick.
            payloads: the states' payloads as :meth:`subscribe_state_payloads` gave them
                (each a valid state of this run and tick; receivers check again).
        """
        self._check_open()
        self._put(tick_key(self.run_id), join_tick(self.run_id, tick, payloads))

    def publish_shard(self, drone_ids: tuple[int, ...], tick: int, payloads: list[bytes],
                      monitor: bool = False) -> None:
        """As :meth:`publish_tick`, for a shard's drones, on ``shard_key(run, drone_ids,
        monitor)``."""
        self._check_open()
        self._put(shard_key(self.run_id, drone_ids, monitor),
                  join_tick(self.run_id, tick, payloads))

    def shard_feed(self, keep: Callable[[int, int], bool] | None = None) -> Feed:
        """As :meth:`tick_feed`, for every other shard's combined messages."""
        return self._feed(shard_pattern(self.run_id), shard_key(self.run_id, (0,)),
                          self._states_of_tick(keep))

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
            lambda key, payload: self._on_tick(key, payload, callback, keep))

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
        return self._feed(key, wake, self._states_of_state)

    def tick_feed(self, keep: Callable[[int, int], bool] | None = None) -> Feed:
        """As :meth:`state_feed`, for the star's combined tick messages; ``keep`` as for
        :meth:`subscribe_ticks` (called on the reader's thread)."""
        return self._feed(tick_key(self.run_id), tick_key(self.run_id),
                          self._states_of_tick(keep))

    def _feed(self, key: str, wake_key: str,
              states_of: Callable[[str, bytes], list[StateMessage]]) -> _ChannelFeed:
        self._check_open()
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
        self._subscribe_decoded(monitor_pattern(self.run_id), callback)
        self._declare_subscriber(
            shard_pattern(self.run_id, monitor=True),
            lambda key, payload: self._on_tick(key, payload, each_state(callback), None))

    def subscribe_control(self, callback: Callable[[ControlMessage], None]) -> None:
        """Call ``callback`` (on a Zenoh thread) for every valid control message from
        another session."""
        self._declare_subscriber(
            control_key(self.run_id), lambda _key, payload: self._on_control(payload, callback)
        )

    def publish_steer(self, msg: SteerMessage) -> None:
        """Publish ``msg`` on ``steer_key(run)``.

        Raises:
            ValueError: ``msg`` belongs to another run.
            RuntimeError: the bus is closed.
        """
        self._check_outgoing(msg)
        self._put(steer_key(self.run_id), encode_steer(msg))

    def subscribe_steer(self, callback: Callable[[SteerMessage], None]) -> None:
        """Call ``callback`` (on a Zenoh thread) for every well-formed setpoint of this
        run from another session."""
        self._declare_subscriber(
            steer_key(self.run_id), lambda _key, payload: self._on_steer(payload, callback)
        )

    def publish_gate(self, msg: GateMessage) -> None:
        """Publish ``msg`` on ``gate_key(run)``.

        Raises:
            ValueError: ``msg`` belongs to another run.
            RuntimeError: the bus is closed.
        """
        self._check_outgoing(msg)
        self._put(gate_key(self.run_id), encode_gate(msg))

    def subscribe_gate(self, callback: Callable[[GateMessage], None]) -> None:
        """Call ``callback`` (on a Zenoh thread) for every valid gate message of this
        run from another session."""
        self._declare_subscriber(
            gate_key(self.run_id), lambda _key, payload: self._on_gate(payload, callback)
        )

    def publish_report(self, msg: LinkReport) -> None:
        """Publish ``msg`` on ``report_key(run, msg.drone_id)``."""
        self._check_outgoing(msg)
        self._put(report_key(self.run_id, msg.drone_id), encode_report(msg))

    def subscribe_reports(self, callback: Callable[[LinkReport], None]) -> None:
        """Call ``callback`` for every valid link report of this run from another
        session (on a Zenoh thread)."""
        self._declare_subscriber(report_pattern(self.run_id),
                                 lambda key, payload: self._on_report(key, payload, callback))

    def declare_alive(self, drone_id: int, timeout_s: float = 1.0) -> None:
        """Declare the liveliness token ``alive_key(run, drone_id)``.

        Once the session has a link (if it connects anywhere), a liveliness query and the
        liveliness history (for ``timeout_s`` [s]) check that no token of that
        id is alive; ``timeout_s = 0`` checks only the tokens already seen (for a caller
        that was handed its id, as a launch's own drones are). Race window: two buses
        that declare the same id before either's token has reached the other both
        succeed (propagation takes about a millisecond on loopback, longer just after the
        session opened); after that Zenoh keeps one entry per key, and the first holder
        to leave makes watchers see the id gone.

        Raises:
            IdInUseError: a token for that id is alive (here or elsewhere in the run).
            RuntimeError: the bus is closed.
        """
        self._check_open()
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
        taken = timeout_s > 0 and any(
            r.ok is not None for r in self._session.liveliness().get(key, timeout=timeout_s))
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

    def withdraw_alive(self, drone_id: int) -> None:
        """Undeclare this bus's token for ``drone_id`` (none held: nothing)."""
        with self._lock:
            token = self._tokens.pop(drone_id, None)
        if token is not None and not self._closed:
            token.undeclare()

    def watch_alive(self, callback: Callable[[int, bool], None]) -> None:
        """Call ``callback(drone_id, alive)`` (on a Zenoh thread) on every join and leave,
        starting with the tokens alive now."""
        self._check_open()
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
        self._check_open()
        index = file_index(files)

        def answer(query: zenoh.Query) -> None:
            reply = file_answer(key, str(query.key_expr), files, index)
            if reply is not None:
                query.reply(reply[0], reply[1])
                if reply[2]:
                    on_bye()

        q = self._session.declare_queryable(f"{key}/**", answer)
        with self._lock:
            self._subscribers.append(q)

    def fetch(self, key: str, timeout_s: float) -> bytes | None:
        """The first answer to a query on ``key`` within ``timeout_s`` [s], or None."""
        self._check_open()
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
