"""The lock-step protocol as plain code: the inbox that buffers neighbours' states by
tick, whom a state goes to, how long a drone waits, and the pacing constants.

Every communication tick ``k`` a drone publishes its state, then waits until the tick-``k``
state of every drone its reference reads (its *talkers*) is in, so a distributed run
equals the in-process engine's to round-off. It may run up to :data:`SLACK_TICKS` ahead
of the drones that read it (its *listeners*), which tell it how far they are: a pipeline
rather than a barrier, so a drone seldom waits for states that are on their way. It
re-sends its last :data:`KEEP_SENT` states every :data:`RESEND_S` while it waits, since
Zenoh keeps no history for late joiners.

No transport here: a :class:`StateInbox` reads any :class:`~swarm.link.transport.bus.Feed`
(a Zenoh bus's, an in-process bus's, or a :class:`~swarm.link.transport.bus.QueueFeed`), and
``agents.drone`` calls these pieces on whichever bus it was given.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from dataclasses import replace
from typing import NamedTuple

from swarm.link.messages import Bit, Flags, StateMessage
from swarm.link.transport.bus import Feed, QueueFeed

__all__ = [
    "KEEP_SENT",
    "PACE_TICKS",
    "RESEND_S",
    "SLACK_TICKS",
    "Gathered",
    "Received",
    "StateInbox",
    "ahead_limit",
    "recipients",
    "wait_turn",
]

RESEND_S = 0.05  # re-send the recent states when a drone waits this long [s]
SLACK_TICKS = 8  # how many ticks a drone may run ahead of its listeners
PACE_TICKS = 4  # a talker that does not read a drone hears from it every this many ticks
KEEP_SENT = SLACK_TICKS + PACE_TICKS + 2  # the states re-sent: any a listener may lack


def ahead_limit(n_drones: int) -> int:
    """How many ticks past a drone's own a lock-step state can be: each drone runs at
    most ``SLACK_TICKS`` ahead of its listeners, so across a graph of ``n_drones`` at
    most that many times ``n_drones - 1`` (a last state goes to every drone), and one
    more for a state sent before its sender waits. No honest sender goes beyond."""
    return SLACK_TICKS * max(n_drones - 1, 1) + 1


def _same_state(a: StateMessage, b: StateMessage) -> bool:
    """Whether two states of one sender and tick say the same (a re-send is flagged)."""
    return a == b or replace(a, flags=a.flags & ~Flags.RESEND) == replace(
        b, flags=b.flags & ~Flags.RESEND)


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


class StateInbox:
    """Neighbours' states, buffered by tick for lock-step.

    It takes them from a :class:`Feed`: a bus's own (``bus.state_feed()``, read on
    this thread), or by default a :class:`QueueFeed` that :meth:`put` fills from any
    thread. Everything else runs on the one thread that reads it (the drone's loop),
    which files the states as it waits. Lock-step mode calls :meth:`wait_for` once per
    tick k; that drops every message of a tick below k, and later ones below k are
    dropped as they are filed, so memory is bounded by the ticks the other drones are
    ahead. Real-time mode reads :meth:`latest`.

    A state no honest drone sends is counted and dropped, never used: a second one of a
    sender and tick that says something else (the first stands), and, with
    ``ahead_limit``, one for a tick more than that many past the tick waited for (see
    :func:`ahead_limit`). Anyone who reaches an unauthenticated bus can publish them.

    Args:
        ids: if given, only these drones' messages are kept (the neighbours).
        feed: where the states come from (default: a new :class:`QueueFeed`).
        ahead_limit: ticks past the one waited for beyond which a state is refused
            (lock-step; None: no limit, as in real time, where senders are not held).
    """

    def __init__(self, ids: Iterable[int] | None = None, feed: Feed | None = None,
                 ahead_limit: int | None = None) -> None:
        self._ids = None if ids is None else frozenset(ids)
        self._feed = QueueFeed() if feed is None else feed
        self._ahead_limit = ahead_limit
        self._by_tick: dict[int, dict[int, StateMessage]] = {}
        self._latest: dict[int, Received] = {}
        self._floor = 0
        self.dropped_stale = 0
        """Messages that came too late to be of use: for a tick already passed, and not
        their sender's newest (that one still tells how far the sender is)."""
        self.conflicting = 0
        """States of a sender and tick already filed that said something else (dropped)."""
        self.too_far_ahead = 0
        """States for a tick past ``ahead_limit`` (dropped)."""
        self.taken: dict[int, int] = {}
        """States taken, by sender: every one not refused above, late ones included."""

    def put(self, msg: StateMessage) -> None:
        """Queue ``msg`` (any thread; only with the default :class:`QueueFeed`). When
        filed, a repeat of the same drone and tick replaces the earlier one (one that
        says something else is refused, above)."""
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
        if self._ahead_limit is not None and msg.tick > self._floor + self._ahead_limit:
            self.too_far_ahead += 1
            return
        filed = self._by_tick.get(msg.tick, {}).get(msg.drone_id)
        if filed is not None and not _same_state(filed, msg):
            self.conflicting += 1
            return
        self.taken[msg.drone_id] = self.taken.get(msg.drone_id, 0) + 1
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


def recipients(tick: int, flags: int, talk: set[int], listen: set[int],
               paced: bool = True) -> set[int]:
    """Whom a lock-step state goes to: the listeners; every ``PACE_TICKS`` (and when
    re-sent) the talkers too, which only learn from it how far the sender is; with
    ``paced`` False (real time) both, every tick. (A last state goes to every drone:
    the caller sees to that.)"""
    if not paced or tick % PACE_TICKS == 0 or flags & Bit.RESEND:
        return talk | listen
    return listen


def wait_turn(inbox: StateInbox, tick: int, talk: set[int], listen: set[int],
              deadline_s: float, last: bool = False) -> Gathered:
    """Wait for the talkers' tick-``tick`` states, with no listener more than
    ``SLACK_TICKS`` behind; ``last``: only until every listener has sent its last state
    (a drone that left before would look lost to them)."""
    talk = set() if last else talk
    return inbox.wait_for(tick, talk, deadline_s, paced=listen - talk,
                          slack=0 if last else SLACK_TICKS)
