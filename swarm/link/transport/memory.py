"""The in-process bus: every :class:`InProcessBus` of one :class:`InProcessHub` reaches
the others of that hub, with no socket and no thread of its own.

It implements the whole :class:`~swarm.link.transport.bus.Bus`, so ``agents.drone.Drone`` and
``swarm.link.launch.Coordinator`` run on it unchanged: several drones on threads of one test
process fly the lock-step protocol exactly as processes do over Zenoh. Payloads are
encoded and decoded by the same code as over Zenoh (:class:`_BusCore`), so malformed,
foreign-run and wrong-version payloads (injected with :meth:`InProcessBus.publish_raw`)
are counted the same way; keys are matched as Zenoh matches them
(:func:`~swarm.link.transport.keys.key_matches`, ``$*`` and ``**`` included).

Delivery is synchronous: a publication returns after every matching subscriber's
callback has run, in the publisher's thread, outside any hub lock (callbacks may
publish). A feed (:meth:`InProcessBus.state_feed`) only queues the payload there; its
reader decodes and filters it on its own thread, as a Zenoh channel feed does.
Liveliness has no race: a second token for an id raises at once. What differs from Zenoh
is only what no test of the protocol should rely on: no message is ever lost or late.
"""

from __future__ import annotations

import itertools
import queue
import threading
import time
from collections.abc import Callable, Iterable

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
from swarm.link.transport.keys import (
    addressed_pattern,
    alive_key,
    alive_pattern,
    control_key,
    gate_key,
    key_matches,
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

__all__ = ["InProcessBus", "InProcessHub"]

Deliver = Callable[[str, bytes], None]  # (key, payload), on the publisher's thread
# A queryable: the reply to a query on a key, and what to call once it is delivered.
Answer = Callable[[str], "tuple[bytes, Callable[[], None] | None] | None"]


class InProcessHub:
    """A loopback "network" for :class:`InProcessBus` objects in one process: the
    subscriptions, liveliness tokens and queryables of its buses."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._subs: list[tuple[str, InProcessBus, Deliver]] = []
        self._watchers: list[tuple[str, InProcessBus, Callable[[str, bool], None]]] = []
        self._tokens: dict[str, InProcessBus] = {}
        self._queryables: list[tuple[str, InProcessBus, Answer]] = []
        self._serial = itertools.count(1)  # session ids: deterministic, unique per hub

    def bus(self, run_id: str) -> InProcessBus:
        """A new bus of run ``run_id`` on this hub."""
        return InProcessBus(self, run_id)

    def _next_zid(self) -> str:
        return f"{next(self._serial):032x}"

    def _put(self, sender: InProcessBus, key: str, payload: bytes) -> None:
        with self._lock:
            targets = [fn for pat, bus, fn in self._subs
                       if bus is not sender and key_matches(pat, key)]
        for fn in targets:
            fn(key, payload)

    def _subscribe(self, bus: InProcessBus, pattern: str, fn: Deliver) -> None:
        with self._lock:
            self._subs.append((pattern, bus, fn))

    def _declare_token(self, bus: InProcessBus, key: str, drone_id: int) -> None:
        with self._lock:
            if key in self._tokens:
                raise IdInUseError(
                    f"drone {drone_id} already has a live token in run {bus.run_id!r} ({key})")
            self._tokens[key] = bus
            targets = [fn for pat, _, fn in self._watchers if key_matches(pat, key)]
        for fn in targets:
            fn(key, True)

    def _withdraw_token(self, bus: InProcessBus, key: str) -> None:
        with self._lock:
            if self._tokens.get(key) is not bus:
                return
            del self._tokens[key]
            targets = [fn for pat, _, fn in self._watchers if key_matches(pat, key)]
        for fn in targets:
            fn(key, False)

    def _watch(self, bus: InProcessBus, pattern: str, fn: Callable[[str, bool], None]) -> None:
        with self._lock:
            self._watchers.append((pattern, bus, fn))
            history = [k for k in self._tokens if key_matches(pattern, k)]
        for key in history:
            fn(key, True)

    def _serve(self, bus: InProcessBus, pattern: str, answer: Answer) -> None:
        with self._lock:
            self._queryables.append((pattern, bus, answer))

    def _query(self, key: str) -> tuple[bytes, Callable[[], None] | None] | None:
        """The first answer of a queryable matching ``key`` (any bus's, the asker's
        too, as a Zenoh get), and what to do once it is delivered."""
        with self._lock:
            answers = [fn for pat, _, fn in self._queryables if key_matches(pat, key)]
        for answer in answers:
            reply = answer(key)
            if reply is not None:
                return reply
        return None

    def _detach(self, bus: InProcessBus) -> None:
        with self._lock:
            self._subs = [s for s in self._subs if s[1] is not bus]
            self._watchers = [w for w in self._watchers if w[1] is not bus]
            self._queryables = [q for q in self._queryables if q[1] is not bus]
            gone = [k for k, owner in self._tokens.items() if owner is bus]
            for key in gone:
                del self._tokens[key]
            events = [(fn, key) for key in gone
                      for pat, _, fn in self._watchers if key_matches(pat, key)]
        for fn, key in events:
            fn(key, False)


class _HubFeed:
    """A :class:`~swarm.link.transport.bus.Feed` of one hub subscription: the publisher's
    thread only queues ``(key, payload)``; :meth:`get` decodes and filters on the
    reader's thread (so ``keep`` callbacks and the counters run there, as over Zenoh).

    Args:
        states_of: the valid states of one sample (the bus's decoding and filtering).
    """

    _WAKE = None  # the queued item that ends a wait

    def __init__(self, states_of: Callable[[str, bytes], list[StateMessage]]) -> None:
        self._states_of = states_of
        self._queue: queue.SimpleQueue[tuple[str, bytes] | None] = queue.SimpleQueue()
        self.closed = False

    def deliver(self, key: str, payload: bytes) -> None:
        """Queue one sample (the publisher's thread)."""
        self._queue.put((key, payload))

    def wake(self) -> None:
        """End the reader's wait now (any thread)."""
        self._queue.put(self._WAKE)

    def close(self) -> None:
        """The bus closed: every wait from now on ends at once, woken."""
        self.closed = True
        self.wake()

    def get(self, timeout_s: float) -> tuple[list[tuple[StateMessage, float]], bool]:
        """What arrived (with when it was taken), and whether a wake came: blocks up to
        ``timeout_s`` for the first sample (0: no wait), then takes all queued."""
        got: list[tuple[StateMessage, float]] = []
        woken = self.closed
        try:
            item = (self._queue.get_nowait() if timeout_s <= 0 or self.closed
                    else self._queue.get(timeout=timeout_s))
            while True:
                if item is self._WAKE:
                    woken = True
                elif not self.closed:
                    now = time.monotonic()
                    got += [(m, now) for m in self._states_of(*item)]
                item = self._queue.get_nowait()
        except queue.Empty:
            pass
        return got, woken


class InProcessBus(_BusCore):
    """A :class:`~swarm.link.transport.bus.Bus` whose messages travel through an
    :class:`InProcessHub`. Create it with :meth:`InProcessHub.bus`."""

    def __init__(self, hub: InProcessHub, run_id: str) -> None:
        super().__init__(run_id)
        self._hub = hub
        self._zid = hub._next_zid()
        self._feeds: list[_HubFeed] = []
        self._feeds_lock = threading.Lock()
        hub._watch(self, alive_pattern(run_id),
                   lambda key, alive: self._on_alive(key, alive, self._track_alive))

    @property
    def zid(self) -> str:
        """This bus's id on its hub (hex, as a Zenoh session id)."""
        return self._zid

    # outbound ------------------------------------------------------------------------
    def _put(self, key: str, payload: bytes) -> None:
        self._count("sent")
        self._hub._put(self, key, payload)

    def publish_state(self, msg: StateMessage, to: Iterable[int] | None = None) -> None:
        """Publish ``msg`` on ``state_key(run, msg.drone_id, to)``: to every state
        subscriber of the hub's other buses, and to the feeds of the drones ``to``."""
        self._check_outgoing(msg)
        self._put(state_key(self.run_id, msg.drone_id, to), encode_state(msg))

    def publish_monitor(self, msg: StateMessage) -> None:
        """As :meth:`publish_state`, on ``monitor_key(run, msg.drone_id)``."""
        self._check_outgoing(msg)
        self._put(monitor_key(self.run_id, msg.drone_id), encode_state(msg))

    def publish_control(self, msg: ControlMessage) -> None:
        """Publish ``msg`` on ``control_key(run)``."""
        self._check_outgoing(msg)
        self._put(control_key(self.run_id), encode_control(msg))

    def publish_tick(self, tick: int, payloads: list[bytes]) -> None:
        """Publish one tick's state payloads of several drones as one message (star)."""
        self._check_open()
        self._put(tick_key(self.run_id), join_tick(self.run_id, tick, payloads))

    def publish_shard(self, drone_ids: tuple[int, ...], tick: int, payloads: list[bytes],
                      monitor: bool = False) -> None:
        """As :meth:`publish_tick`, for a shard's drones, on ``shard_key(run, drone_ids,
        monitor)``."""
        self._check_open()
        self._put(shard_key(self.run_id, drone_ids, monitor),
                  join_tick(self.run_id, tick, payloads))

    def publish_raw(self, key: str, payload: bytes) -> None:
        """Put arbitrary bytes on any key (fault injection, tests); not counted."""
        self._check_open()
        self._hub._put(self, key, bytes(payload))

    # inbound -------------------------------------------------------------------------
    def _subscribe(self, pattern: str, on_payload: Deliver) -> None:
        self._check_open()
        self._hub._subscribe(self, pattern, on_payload)

    def subscribe_states(self, callback: Callable[[StateMessage], None],
                         sender: int | None = None) -> None:
        """Call ``callback`` for every valid state of the run from another bus (or only
        for drone ``sender``'s), however addressed."""
        self._subscribe(state_pattern(self.run_id, sender),
                        lambda key, payload: self._on_state(key, payload, callback))

    def subscribe_state_payloads(self, callback: Callable[[StateHead, bytes], None]) -> None:
        """As :meth:`subscribe_states` for a relay: ``callback(head, payload)``."""
        self._subscribe(state_pattern(self.run_id),
                        lambda key, payload: self._on_state_payload(key, payload, callback))

    def subscribe_monitor(self, callback: Callable[[StateMessage], None]) -> None:
        """Call ``callback`` for every valid state on the monitor keys from another bus."""
        self._subscribe(monitor_pattern(self.run_id),
                        lambda key, payload: self._on_state(key, payload, callback))
        self._subscribe(shard_pattern(self.run_id, monitor=True),
                        lambda key, payload: self._on_tick(key, payload, each_state(callback),
                                                            None))

    def subscribe_control(self, callback: Callable[[ControlMessage], None]) -> None:
        """Call ``callback`` for every valid control message from another bus."""
        self._subscribe(control_key(self.run_id),
                        lambda _key, payload: self._on_control(payload, callback))

    def publish_steer(self, msg: SteerMessage) -> None:
        """Publish ``msg`` on ``steer_key(run)``."""
        self._check_outgoing(msg)
        self._put(steer_key(self.run_id), encode_steer(msg))

    def subscribe_steer(self, callback: Callable[[SteerMessage], None]) -> None:
        """Call ``callback`` for every well-formed setpoint of this run from another bus."""
        self._subscribe(steer_key(self.run_id),
                        lambda _key, payload: self._on_steer(payload, callback))

    def publish_gate(self, msg: GateMessage) -> None:
        """Publish ``msg`` on ``gate_key(run)``."""
        self._check_outgoing(msg)
        self._put(gate_key(self.run_id), encode_gate(msg))

    def subscribe_gate(self, callback: Callable[[GateMessage], None]) -> None:
        """Call ``callback`` for every valid gate message of this run from another bus."""
        self._subscribe(gate_key(self.run_id),
                        lambda _key, payload: self._on_gate(payload, callback))

    def publish_report(self, msg: LinkReport) -> None:
        """Publish ``msg`` on ``report_key(run, msg.drone_id)``."""
        self._check_outgoing(msg)
        self._put(report_key(self.run_id, msg.drone_id), encode_report(msg))

    def subscribe_reports(self, callback: Callable[[LinkReport], None]) -> None:
        """Call ``callback`` for every valid link report of this run from another
        bus."""
        self._subscribe(report_pattern(self.run_id),
                        lambda key, payload: self._on_report(key, payload, callback))

    def subscribe_ticks(self, callback: Callable[[int, list[StateMessage]], None],
                        keep: Callable[[int, int], bool] | None = None) -> None:
        """Call ``callback(tick, states)`` for every valid combined tick message;
        ``keep(drone_id, flags)`` says which states to decode (None: all)."""
        self._subscribe(tick_key(self.run_id),
                        lambda key, payload: self._on_tick(key, payload, callback, keep))

    def state_feed(self, for_id: int | None = None) -> Feed:
        """The run's states from other buses, decoded on the reader's thread; with
        ``for_id`` only those addressed to that drone (``publish_state(.., to)``)."""
        pattern = (state_pattern(self.run_id) if for_id is None
                   else addressed_pattern(self.run_id, for_id))
        return self._feed(pattern, self._states_of_state)

    def tick_feed(self, keep: Callable[[int, int], bool] | None = None) -> Feed:
        """As :meth:`state_feed`, for the combined tick messages (``keep`` is called on
        the reader's thread)."""
        return self._feed(tick_key(self.run_id), self._states_of_tick(keep))

    def shard_feed(self, keep: Callable[[int, int], bool] | None = None) -> Feed:
        """As :meth:`tick_feed`, for every other shard's combined messages."""
        return self._feed(shard_pattern(self.run_id), self._states_of_tick(keep))

    def _feed(self, pattern: str,
              states_of: Callable[[str, bytes], list[StateMessage]]) -> _HubFeed:
        feed = _HubFeed(states_of)
        self._subscribe(pattern, feed.deliver)
        with self._feeds_lock:
            self._feeds.append(feed)
        return feed

    # liveliness ----------------------------------------------------------------------
    def declare_alive(self, drone_id: int, timeout_s: float = 1.0) -> None:
        """Hold the token ``alive_key(run, drone_id)`` until :meth:`close`. The hub knows
        every token at once, so ``timeout_s`` (Zenoh's wait for remote tokens) is unused.

        Raises:
            IdInUseError: a bus of the hub (this one included) already holds it.
        """
        self._check_open()
        self._hub._declare_token(self, alive_key(self.run_id, drone_id), drone_id)

    def withdraw_alive(self, drone_id: int) -> None:
        """Give up the token for ``drone_id`` (none held by this bus: nothing)."""
        self._check_open()
        self._hub._withdraw_token(self, alive_key(self.run_id, drone_id))

    def watch_alive(self, callback: Callable[[int, bool], None]) -> None:
        """Call ``callback(drone_id, alive)`` on joins and leaves, alive tokens first."""
        self._check_open()
        self._hub._watch(self, alive_pattern(self.run_id),
                         lambda key, alive: self._on_alive(key, alive, callback))

    # files ---------------------------------------------------------------------------
    def serve_files(self, key: str, files: dict[str, bytes],
                    on_bye: Callable[[], None]) -> None:
        """Answer queries on ``key/**`` as ``ZenohBus.serve_files`` does (the asker's
        thread runs the answer)."""
        self._check_open()
        index = file_index(files)

        def answer(asked: str) -> tuple[bytes, Callable[[], None] | None] | None:
            reply = file_answer(key, asked, files, index)
            if reply is None:
                return None
            return reply[1], on_bye if reply[2] else None

        self._hub._serve(self, f"{key}/**", answer)

    def fetch(self, key: str, timeout_s: float) -> bytes | None:
        """The first answer to a query on ``key``, or None (at once: ``timeout_s`` is
        how long Zenoh would wait for a late one)."""
        self._check_open()
        got = self._hub._query(key)
        if got is None:
            return None
        payload, after = got
        if after is not None:  # (the bye: called once the reply is out, as over Zenoh)
            after()
        return payload

    def close(self) -> None:
        """Leave the hub: tokens vanish (watchers see them go), feeds' waits end;
        idempotent."""
        if self._closed:
            return
        self._closed = True
        self._hub._detach(self)
        with self._feeds_lock:
            for feed in self._feeds:
                feed.close()
