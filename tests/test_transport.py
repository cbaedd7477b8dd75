"""Transport: real Zenoh sessions on loopback (multicast off), the in-process bus, the inbox."""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from swarm.link.lockstep import StateInbox
from swarm.link.messages import ControlMessage, Flags, StateMessage, decode_state, encode_state
from swarm.link.transport import (
    Bus,
    Endpoints,
    IdInUseError,
    InProcessBus,
    InProcessHub,
    ZenohBus,
    add_endpoint_arguments,
    alive_key,
    control_key,
    endpoints_from_args,
    free_tcp_endpoint,
    monitor_key,
    state_key,
    tick_key,
    zenoh_config,
)

REPO = Path(__file__).resolve().parents[1]
DEADLINE_S = 5.0


def state(run_id: str, drone_id: int, tick: int = 0, t: float = 0.0) -> StateMessage:
    return StateMessage(
        run_id=run_id,
        drone_id=drone_id,
        tick=tick,
        t=t,
        state=np.full(12, float(drone_id)),
        disturbance=np.full(4, np.nan),
        reference=np.zeros(3),
        rotor_speed=np.full(4, 400.0),
    )


def wait_until(pred: Callable[[], bool], timeout_s: float = DEADLINE_S) -> bool:
    """Poll ``pred`` until it holds or the deadline passes."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.002)
    return pred()


def publish_until(
    publish: Callable[[], None], pred: Callable[[], bool], timeout_s: float = DEADLINE_S
) -> bool:
    """Publish repeatedly until ``pred`` holds: a subscriber that is not yet known to
    the publisher's session misses what is published (Zenoh keeps no history)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        publish()
        if wait_until(pred, 0.02):
            return True
    return pred()


class Inbox:
    """A thread-safe list of what a callback received."""

    def __init__(self) -> None:
        self.items: list[object] = []
        self._lock = threading.Lock()

    def __call__(self, *args: object) -> None:
        with self._lock:
            self.items.append(args[0] if len(args) == 1 else args)

    def snapshot(self) -> list[object]:
        with self._lock:
            return list(self.items)


@pytest.fixture
def hub_endpoint() -> str:
    return free_tcp_endpoint()


@pytest.fixture
def zbus(hub_endpoint: str) -> Iterator[Callable[..., ZenohBus]]:
    """Factory: ``zbus(run_id, hub=True)`` listens on the hub endpoint, else connects."""
    made: list[ZenohBus] = []

    def make(run_id: str = "run-a", hub: bool = False, **kw: object) -> ZenohBus:
        eps = (
            Endpoints(listen=(hub_endpoint,), **kw)  # type: ignore[arg-type]
            if hub
            else Endpoints(connect=(hub_endpoint,), **kw)  # type: ignore[arg-type]
        )
        bus = ZenohBus(run_id, eps)
        made.append(bus)
        return bus

    yield make
    for bus in made:
        bus.close()


# --------------------------------------------------------------------------------- config


def test_default_config_listens_on_loopback_only() -> None:
    config = zenoh_config(Endpoints())
    assert json.loads(config.get_json("listen/endpoints")) == ["tcp/127.0.0.1:0"]
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False
    text = str(config)
    assert "0.0.0.0" not in text and "[::]" not in text
    router = zenoh_config(Endpoints(mode="router"))
    assert json.loads(router.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7447"]
    client = zenoh_config(Endpoints(mode="client", connect=("tcp/127.0.0.1:7447",)))
    assert json.loads(client.get_json("listen/endpoints")) == []


def test_config_honours_explicit_endpoints_and_file(tmp_path: Path) -> None:
    config = zenoh_config(
        Endpoints(listen=("tcp/0.0.0.0:7447",), connect=("tcp/10.0.0.1:7447",), lease_ms=1000)
    )
    assert json.loads(config.get_json("listen/endpoints")) == ["tcp/0.0.0.0:7447"]
    assert json.loads(config.get_json("connect/endpoints")) == ["tcp/10.0.0.1:7447"]
    assert json.loads(config.get_json("transport/link/tx/lease")) == 1000

    with_listen = tmp_path / "a.json5"
    with_listen.write_text('{ mode: "client", listen: { endpoints: ["tcp/127.0.0.2:0"] } }')
    config = zenoh_config(Endpoints(config_path=str(with_listen)))
    assert json.loads(config.get_json("mode")) == "client"
    assert json.loads(config.get_json("listen/endpoints")) == ["tcp/127.0.0.2:0"]
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False

    without_listen = tmp_path / "b.json5"
    without_listen.write_text("{ /* nothing about listening */ }")
    config = zenoh_config(Endpoints(config_path=str(without_listen), mode="peer"))
    assert json.loads(config.get_json("listen/endpoints")) == ["tcp/127.0.0.1:0"]

    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: ")
    with pytest.raises(ValueError, match=r"bad\.json5"):
        zenoh_config(Endpoints(config_path=str(bad)))


def test_endpoints_validation_and_cli_flags() -> None:
    with pytest.raises(ValueError, match="mode"):
        Endpoints(mode="hub")
    with pytest.raises(ValueError, match="endpoints look like"):
        Endpoints(listen=("127.0.0.1:7447",))
    with pytest.raises(ValueError, match="lease_ms"):
        Endpoints(lease_ms=0)
    assert Endpoints(listen="tcp/127.0.0.1:1").listen == ("tcp/127.0.0.1:1",)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="zenoh config"):
        zenoh_config(Endpoints(connect=("tcp/",)))

    parser = argparse.ArgumentParser()
    add_endpoint_arguments(parser)
    ns = parser.parse_args(
        ["--listen", "tcp/127.0.0.1:1", "-l", "tcp/127.0.0.1:2", "--connect", "tcp/h:3",
         "--mode", "client", "--lease-ms", "500", "--config", "z.json5"]
    )  # fmt: skip
    assert endpoints_from_args(ns) == Endpoints(
        listen=("tcp/127.0.0.1:1", "tcp/127.0.0.1:2"),
        connect=("tcp/h:3",),
        config_path="z.json5",
        mode="client",
        lease_ms=500,
    )
    assert endpoints_from_args(parser.parse_args([])) == Endpoints()


def test_keys_and_run_id_validation() -> None:
    assert state_key("r1", 3) == "swarm/r1/drone/3/state"
    assert state_key("r1", 3, to=[12, 4, 4]) == "swarm/r1/drone/3/state/to_4_12_"
    assert alive_key("r1", 3) == "swarm/r1/alive/3"
    assert control_key("r1") == "swarm/r1/ctl"
    for bad in ("a/b", "a*", "$x", "", "x" * 33):
        with pytest.raises(ValueError, match="run id"):
            state_key(bad, 0)
    with pytest.raises(ValueError, match="drone id"):
        state_key("r1", 70000)
    assert free_tcp_endpoint().startswith("tcp/127.0.0.1:")


# ---------------------------------------------------------------------------- zenoh bus


@pytest.mark.network  # Zenoh sessions
def test_two_peers_exchange_states_and_control(zbus: Callable[..., ZenohBus]) -> None:
    a, b = zbus(hub=True), zbus()
    assert isinstance(a, Bus)
    got_a, got_b, ctl_b = Inbox(), Inbox(), Inbox()
    a.subscribe_states(got_a)
    b.subscribe_states(got_b)
    b.subscribe_control(ctl_b)

    assert publish_until(lambda: a.publish_state(state("run-a", 1)), lambda: got_b.snapshot())
    assert publish_until(lambda: b.publish_state(state("run-a", 2)), lambda: got_a.snapshot())
    assert {m.drone_id for m in got_b.snapshot()} == {1}  # b never saw its own
    assert {m.drone_id for m in got_a.snapshot()} == {2}  # a never saw its own
    np.testing.assert_array_equal(got_b.snapshot()[0].state, np.full(12, 1.0))

    stop = ControlMessage("run-a", "stop", t=1.5)
    assert publish_until(lambda: a.publish_control(stop), lambda: ctl_b.snapshot())
    assert ctl_b.snapshot()[0] == stop
    assert a.stats.sent >= 2 and b.stats.received >= 2
    assert a.stats.malformed == b.stats.malformed == 0

    with pytest.raises(ValueError, match="run"):
        a.publish_state(state("run-b", 1))


@pytest.mark.network  # Zenoh sessions
def test_malformed_payloads_are_counted_and_dropped(zbus: Callable[..., ZenohBus]) -> None:
    a, b = zbus(hub=True), zbus()
    got = Inbox()
    b.subscribe_states(got)
    key = state_key("run-a", 1)
    assert publish_until(lambda: a.publish_raw(key, encode_state(state("run-a", 1))), got.snapshot)

    good = encode_state(state("run-a", 1, tick=99))
    wrong_version = bytearray(good)
    wrong_version[4] = 7
    a.publish_raw(key, b"garbage")
    a.publish_raw(key, good[:50])
    a.publish_raw(key, bytes(wrong_version))
    a.publish_raw(key, encode_state(state("run-z", 1)))  # another run on our key
    a.publish_raw(state_key("run-a", 2), good)  # drone id disagrees with the key
    a.publish_raw(key, good)
    assert wait_until(lambda: any(m.tick == 99 for m in got.snapshot()))
    stats = b.stats
    assert (stats.malformed, stats.wrong_version, stats.foreign_run) == (3, 1, 1)
    assert all(m.run_id == "run-a" for m in got.snapshot())


@pytest.mark.network  # Zenoh sessions
def test_a_state_feed_is_read_on_its_own_thread_and_filters_like_a_callback(
        zbus: Callable[..., ZenohBus]) -> None:
    a, b = zbus(hub=True), zbus()
    inbox = StateInbox(feed=b.state_feed())
    key = state_key("run-a", 1)
    assert publish_until(lambda: a.publish_state(state("run-a", 1)),
                         lambda: inbox.latest(1) is not None)
    good = encode_state(state("run-a", 1, tick=99))
    for payload in (b"garbage", good[:50], encode_state(state("run-z", 1))):
        a.publish_raw(key, payload)
    a.publish_raw(state_key("run-a", 2), good)  # drone id disagrees with the key
    a.publish_raw(key, good)
    got = inbox.wait_for(99, {1}, deadline_s=DEADLINE_S)
    assert not got.missing and got.messages[1].tick == 99
    assert (b.stats.malformed, b.stats.foreign_run) == (2 + 1, 1)
    assert inbox.latest(2) is None
    b.publish_state(state("run-a", 5, tick=99))  # our own: never comes back
    assert inbox.wait_for(99, {5}, deadline_s=0.2).missing == {5}
    with pytest.raises(TypeError, match="feed"):
        inbox.put(state("run-a", 1))


@pytest.mark.network  # Zenoh sessions
def test_an_addressed_feed_gets_only_what_is_addressed_to_it(
        zbus: Callable[..., ZenohBus]) -> None:
    a, b = zbus(hub=True), zbus()
    to_4, everything = StateInbox(feed=b.state_feed(for_id=4)), Inbox()
    b.subscribe_states(everything)
    assert publish_until(lambda: a.publish_state(state("run-a", 1), to=(4, 1)),
                         lambda: to_4.latest(1) is not None)
    for sender, to in ((2, (14, 41)), (3, ()), (5, None), (6, (4,)), (7, (3, 4, 5))):
        a.publish_state(state("run-a", sender, tick=1), to=to)
    assert wait_until(lambda: {m.drone_id for m in everything.snapshot()} >= {2, 3, 5, 6, 7})
    assert wait_until(lambda: to_4.latest(6) is not None and to_4.latest(7) is not None)
    assert [to_4.latest(i) for i in (2, 3, 5)] == [None] * 3  # 14 and 41 are not 4


@pytest.mark.network  # Zenoh sessions
def test_a_feed_wait_times_out_and_wakes_early(zbus: Callable[..., ZenohBus]) -> None:
    bus = zbus(hub=True)
    inbox = StateInbox(feed=bus.state_feed())
    t0 = time.monotonic()
    assert inbox.wait_for(0, {1}, deadline_s=0.1).missing == {1}
    took = time.monotonic() - t0
    assert 0.1 <= took < 0.1 + 0.5, took  # the alarm thread's granularity is ms
    threading.Timer(0.05, inbox.wake).start()
    t0 = time.monotonic()
    assert inbox.wait_for(0, {1}, deadline_s=DEADLINE_S).missing == {1}
    assert time.monotonic() - t0 < DEADLINE_S / 2
    bus.close()
    assert inbox.wait_for(0, {1}, deadline_s=DEADLINE_S).missing == {1}  # closed: no hang


@pytest.mark.network  # Zenoh sessions
def test_the_relay_path_forwards_payloads_and_a_tick_feed_decodes_what_it_keeps(
        zbus: Callable[..., ZenohBus]) -> None:
    hub, a, b = zbus(hub=True), zbus(), zbus()
    heads: Inbox = Inbox()
    hub.subscribe_state_payloads(heads)
    msgs = {i: state("run-a", i, tick=4) for i in (1, 2, 3)}
    assert publish_until(lambda: a.publish_state(msgs[1]), heads.snapshot)
    head, payload = heads.snapshot()[0]
    assert (head.run_id, head.drone_id, head.tick) == ("run-a", 1, 4)
    assert decode_state(payload) == msgs[1]

    last = replace(msgs[3], flags=Flags.STOPPING)
    keep = lambda i, flags: i == 1 or bool(flags & Flags.STOPPING)  # noqa: E731
    inbox = StateInbox(feed=b.tick_feed(keep=keep))
    payloads = [encode_state(m) for m in (msgs[1], msgs[2], last)]
    assert publish_until(lambda: hub.publish_tick(4, payloads),
                         lambda: inbox.latest(1) is not None)
    assert inbox.latest(2) is None  # checked, not decoded
    assert inbox.latest(3) is not None and inbox.latest(3).msg == last
    a.publish_raw(tick_key("run-a"), payloads[0])  # a state where a tick belongs
    assert wait_until(lambda: (inbox.poll(), b.stats.malformed)[1] == 1)


def test_monitor_keys_are_apart_from_the_state_keys() -> None:
    hub = InProcessHub()
    a, b = hub.bus("run-a"), hub.bus("run-a")
    states, monitor = Inbox(), Inbox()
    b.subscribe_states(states)
    b.subscribe_monitor(monitor)
    a.publish_monitor(state("run-a", 1, tick=3))
    a.publish_state(state("run-a", 1, tick=4))
    assert [m.tick for m in monitor.snapshot()] == [3]
    assert [m.tick for m in states.snapshot()] == [4]
    a.publish_raw(monitor_key("run-a", 2), encode_state(state("run-a", 1)))
    assert b.stats.malformed == 1 and len(monitor.snapshot()) == 1


@pytest.mark.network  # Zenoh sessions
def test_subscribers_of_one_key_share_its_samples(zbus: Callable[..., ZenohBus]) -> None:
    """The launcher and its live view both hear the monitor keys, where the bus declares
    one Zenoh subscriber and hands each sample to both: each callback gets every sample
    once, in order, and a subscription on other keys is apart."""
    a, b = zbus(hub=True), zbus()
    first, second, states = Inbox(), Inbox(), Inbox()
    b.subscribe_monitor(first)
    b.subscribe_monitor(second)
    b.subscribe_states(states)
    assert publish_until(lambda: a.publish_monitor(state("run-a", 1, tick=0)),
                         lambda: first.snapshot() and second.snapshot())
    for tick in range(1, 6):
        a.publish_monitor(state("run-a", 1, tick=tick))
    assert wait_until(lambda: second.snapshot()[-1].tick == 5 == first.snapshot()[-1].tick)
    for inbox in (first, second):
        ticks = [m.tick for m in inbox.snapshot()]
        assert ticks == sorted(set(ticks)) and ticks[-5:] == [1, 2, 3, 4, 5]
    assert states.snapshot() == []


@pytest.mark.network  # Zenoh sessions
def test_runs_are_isolated(zbus: Callable[..., ZenohBus]) -> None:
    a1, a2 = zbus("alpha", hub=True), zbus("alpha")
    b1, b2 = zbus("beta"), zbus("beta")
    got_a, got_b = Inbox(), Inbox()
    a2.subscribe_states(got_a)
    b2.subscribe_states(got_b)
    assert publish_until(lambda: a1.publish_state(state("alpha", 1)), got_a.snapshot)
    assert publish_until(lambda: b1.publish_state(state("beta", 1)), got_b.snapshot)
    # Both runs' traffic flowed through the same hub; neither saw the other's.
    assert {m.run_id for m in got_a.snapshot()} == {"alpha"}
    assert {m.run_id for m in got_b.snapshot()} == {"beta"}
    assert a2.stats.foreign_run == b2.stats.foreign_run == 0


@pytest.mark.network  # Zenoh sessions
def test_liveliness_join_leave_and_duplicate_id(zbus: Callable[..., ZenohBus]) -> None:
    a, b, c = zbus(hub=True), zbus(), zbus()
    events = Inbox()
    a.watch_alive(events)
    b.declare_alive(4)
    assert wait_until(lambda: (4, True) in events.snapshot())
    assert wait_until(lambda: c.alive_ids() == {4})
    with pytest.raises(IdInUseError, match="drone 4"):
        c.declare_alive(4)
    with pytest.raises(IdInUseError):
        b.declare_alive(4)
    c.declare_alive(5)
    assert a.wait_alive({4, 5}, DEADLINE_S) == set()

    late = Inbox()  # a watcher added later still hears of the tokens alive now
    c.watch_alive(late)
    assert wait_until(lambda: {(4, True), (5, True)} <= set(late.snapshot()))

    b.close()
    assert wait_until(lambda: (4, False) in events.snapshot())
    assert wait_until(lambda: a.alive_ids() == {5})
    assert a.wait_alive({4}, 0.01) == {4}


@pytest.mark.network  # a Zenoh session in a Python subprocess
def test_sigkilled_process_is_seen_gone(zbus: Callable[..., ZenohBus], hub_endpoint: str) -> None:
    a = zbus(hub=True)
    events = Inbox()
    a.watch_alive(events)
    child = textwrap.dedent(
        f"""
        import time
        from swarm.link.transport import Endpoints, ZenohBus
        bus = ZenohBus("run-a", Endpoints(connect=({hub_endpoint!r},)))
        bus.declare_alive(7)
        print("ready", flush=True)
        time.sleep(60)
        """
    )
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(
        [sys.executable, "-c", child], env=env, stdout=subprocess.PIPE, text=True
    )
    try:
        assert wait_until(lambda: (7, True) in events.snapshot(), 20.0), "child never came up"
        t_kill = time.monotonic()
        os.kill(proc.pid, signal.SIGKILL)
        assert wait_until(lambda: (7, False) in events.snapshot(), 5.0)
        delay = time.monotonic() - t_kill
        print(f"\nSIGKILL seen through liveliness after {delay * 1e3:.1f} ms")
        assert delay < 5.0
    finally:
        proc.kill()
        proc.wait(10)
        assert proc.stdout is not None
        proc.stdout.close()


@pytest.mark.network  # a Zenoh session in a Python subprocess
def test_process_that_forgets_close_still_exits(hub_endpoint: str) -> None:
    # zenoh-python's callback threads are non-daemon: without the exit hook in
    # ZenohBus this child would hang at interpreter exit.
    child = textwrap.dedent(
        f"""
        from swarm.link.transport import Endpoints, ZenohBus
        bus = ZenohBus("run-a", Endpoints(listen=({hub_endpoint!r},)))
        bus.subscribe_states(print)
        bus.watch_alive(print)
        bus.declare_alive(1)
        """
    )
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    done = subprocess.run([sys.executable, "-c", child], env=env, timeout=20, check=False)
    assert done.returncode == 0


@pytest.mark.network  # Zenoh sessions
def test_closed_bus_refuses_and_close_is_idempotent(zbus: Callable[..., ZenohBus]) -> None:
    a = zbus(hub=True)
    a.close()
    a.close()
    with pytest.raises(RuntimeError, match="closed"):
        a.publish_state(state("run-a", 1))


@pytest.mark.network  # Zenoh sessions
def test_client_without_router_fails_clearly() -> None:
    with pytest.raises(ConnectionError, match="zenoh session"):
        ZenohBus("run-a", Endpoints(mode="client", connect=(free_tcp_endpoint(),)))


# ----------------------------------------------------------------------- in-process bus


def test_in_process_bus_delivery_and_filtering() -> None:
    hub = InProcessHub()
    a, b, other = hub.bus("run-a"), hub.bus("run-a"), hub.bus("run-b")
    got_a, got_b, got_other, ctl_b = Inbox(), Inbox(), Inbox(), Inbox()
    a.subscribe_states(got_a)
    b.subscribe_states(got_b)
    other.subscribe_states(got_other)
    b.subscribe_control(ctl_b)

    a.publish_state(state("run-a", 1))  # synchronous: delivered on return
    assert [m.drone_id for m in got_b.snapshot()] == [1]
    assert got_a.snapshot() == [] and got_other.snapshot() == []
    a.publish_control(ControlMessage("run-a", "drop", drone_id=3))
    assert [m.command for m in ctl_b.snapshot()] == ["drop"]

    key = state_key("run-a", 1)
    a.publish_raw(key, b"junk")
    a.publish_raw(key, b"LSWM\x05\x00\x01\x05run-a")  # version 5
    a.publish_raw(key, encode_state(state("run-z", 1)))
    a.publish_raw(control_key("run-a"), encode_state(state("run-a", 1)))  # state on ctl
    assert (b.stats.malformed, b.stats.wrong_version, b.stats.foreign_run) == (2, 1, 1)
    assert b.stats.received == 2 and a.stats.sent == 2

    def boom(_msg: StateMessage) -> None:
        raise RuntimeError("callback bug")

    b.subscribe_states(boom)
    a.publish_state(state("run-a", 1, tick=1))  # does not raise into the publisher
    assert b.stats.callback_errors == 1
    assert len(got_b.snapshot()) == 2


def test_in_process_bus_liveliness() -> None:
    hub = InProcessHub()
    with hub.bus("run-a") as a, hub.bus("run-a") as b:
        assert isinstance(a, InProcessBus) and isinstance(a, Bus)
        events = Inbox()
        a.declare_alive(1)
        b.watch_alive(events)
        assert events.snapshot() == [(1, True)]  # history
        c = hub.bus("run-a")
        c.declare_alive(2)
        with pytest.raises(IdInUseError):
            hub.bus("run-a").declare_alive(2)
        hub.bus("run-b").declare_alive(2)  # another run: no conflict
        assert b.alive_ids() == {1, 2}
        c.close()
        assert events.snapshot() == [(1, True), (2, True), (2, False)]
        assert b.alive_ids() == {1}


# ---------------------------------------------------------------------------- inbox


def test_inbox_wait_for_all_present() -> None:
    inbox = StateInbox()
    for i in (1, 2, 3):
        inbox.put(state("r", i, tick=5))
    got = inbox.wait_for(5, {1, 2, 3}, deadline_s=1.0)
    assert got.missing == frozenset() and sorted(got.messages) == [1, 2, 3]


def test_inbox_reports_missing_after_deadline() -> None:
    inbox = StateInbox()
    inbox.put(state("r", 1, tick=0))
    t0 = time.monotonic()
    messages, missing = inbox.wait_for(0, {1, 2}, deadline_s=0.05)
    elapsed = time.monotonic() - t0
    assert missing == {2} and list(messages) == [1]
    assert 0.04 <= elapsed < 1.0


def test_inbox_wakes_when_message_arrives() -> None:
    inbox = StateInbox()
    threading.Timer(0.02, inbox.put, args=(state("r", 2, tick=3),)).start()
    got = inbox.wait_for(3, {2}, deadline_s=DEADLINE_S)
    assert got.missing == frozenset()


def test_inbox_drops_old_ticks_and_keeps_latest() -> None:
    inbox = StateInbox(ids={1, 2})
    for k in range(5):
        inbox.put(state("r", 1, tick=k))
    inbox.put(state("r", 9, tick=0))  # not a neighbour
    assert inbox.ticks() == [0, 1, 2, 3, 4]
    inbox.wait_for(3, {1}, deadline_s=0.0)
    assert inbox.ticks() == [3, 4]
    inbox.put(state("r", 1, tick=2))  # late: below the floor, and 1 is further on
    inbox.put(state("r", 2, tick=1))  # below the floor too, but 2's newest: it tells how far
    assert inbox.ticks() == [3, 4] and inbox.dropped_stale == 1
    latest = inbox.latest(1)
    assert latest is not None and latest.msg.tick == 4
    assert latest.received_at <= time.monotonic()
    assert inbox.latest(2) is not None and inbox.latest(9) is None


def test_inbox_refuses_what_no_honest_drone_sends() -> None:
    """A second state of a sender and tick that says something else is counted and
    dropped (the first stands; a re-send of the same is no conflict), and one past the
    ahead limit is counted and dropped before it can tell how far its sender is."""
    from swarm.link.lockstep import SLACK_TICKS, ahead_limit

    assert ahead_limit(2) == SLACK_TICKS + 1 and ahead_limit(12) == 11 * SLACK_TICKS + 1
    inbox = StateInbox(ahead_limit=ahead_limit(3))
    first = state("r", 1, tick=2)
    inbox.put(first)
    inbox.put(replace(first, flags=Flags.RESEND))  # the same again: fine
    lie = replace(first, state=np.full(12, 9.0))
    inbox.put(lie)
    got = inbox.wait_for(2, {1}, deadline_s=0.0)
    assert replace(got.messages[1], flags=0) == first and inbox.conflicting == 1
    far = 2 + ahead_limit(3)
    inbox.put(state("r", 1, tick=far))  # just within: an honest drone may be there
    inbox.put(state("r", 1, tick=far + 1))  # past it
    assert inbox.ticks() == [2, far] and inbox.too_far_ahead == 1
    assert inbox.latest(1).msg.tick == far
    loose = StateInbox()  # real time: no limit
    loose.put(state("r", 1, tick=10_000))
    assert loose.ticks() == [10_000] and loose.too_far_ahead == 0


def test_inbox_waits_for_paced_drones_to_come_within_the_slack() -> None:
    inbox = StateInbox()
    inbox.put(state("r", 1, tick=10))
    inbox.put(state("r", 2, tick=6))
    got = inbox.wait_for(10, {1}, deadline_s=0.0, paced={2}, slack=3)
    assert got.missing == {2} and list(got.messages) == [1]  # 2 is 4 ticks behind
    got = inbox.wait_for(10, {1}, deadline_s=0.0, paced={2, 3}, slack=4)
    assert got.missing == {3}  # never heard of
    threading.Timer(0.02, inbox.put, args=(state("r", 3, tick=7),)).start()
    got = inbox.wait_for(10, {1}, deadline_s=DEADLINE_S, paced={2, 3}, slack=4)
    assert got.missing == frozenset() and list(got.messages) == [1]


def test_inbox_wake_ends_a_wait_early() -> None:
    inbox = StateInbox()
    inbox.put(state("r", 1, tick=0))
    threading.Timer(0.02, inbox.wake).start()
    t0 = time.monotonic()
    got = inbox.wait_for(0, {1, 2}, deadline_s=DEADLINE_S)
    assert got.missing == {2} and list(got.messages) == [1]
    assert time.monotonic() - t0 < DEADLINE_S / 2
