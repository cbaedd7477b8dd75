"""The relay itself, on loopback: the delay it adds, in order, its losses as late
chunks, and its partition switch."""

from __future__ import annotations

import socket
import statistics
import threading
import time

import pytest

from net.relay import Faults, Relay, Shaper

pytestmark = pytest.mark.network  # (loopback sockets)


@pytest.fixture
def echo():
    """A TCP echo server on loopback; yields its (host, port)."""
    srv = socket.create_server(("127.0.0.1", 0))
    stop = threading.Event()

    def serve() -> None:
        srv.settimeout(0.1)
        while not stop.is_set():
            try:
                conn, _ = srv.accept()
            except TimeoutError:
                continue
            threading.Thread(target=_echo, args=(conn,), daemon=True).start()

    t = threading.Thread(target=serve, daemon=True)
    t.start()
    yield srv.getsockname()
    stop.set()
    t.join()
    srv.close()


def _echo(conn: socket.socket) -> None:
    with conn:
        while data := conn.recv(65536):
            conn.sendall(data)


def _round_trips(port: int, n: int, gap_s: float = 0.01) -> list[float]:
    """``n`` 8-byte pings, one at a time: each round trip [s]."""
    out = []
    with socket.create_connection(("127.0.0.1", port)) as c:
        c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        for k in range(n):
            t0 = time.monotonic()
            c.sendall(k.to_bytes(8, "big"))
            got = b""
            while len(got) < 8:
                got += c.recv(8 - len(got))
            out.append(time.monotonic() - t0)
            assert int.from_bytes(got, "big") == k
            time.sleep(gap_s)
    return out


def test_the_relay_adds_its_delay_one_way_with_jitter_within_bounds(echo):
    up = Faults(delay_s=0.020, jitter_s=0.005)
    with Relay(("127.0.0.1", 0), echo, up=up) as relay:
        rtt = _round_trips(relay.port, 60)
    # Loopback and the echo cost well under a millisecond; a loaded 2-core machine's
    # scheduler adds a few: the median within 3 ms of 20, and nothing below 15 ms.
    assert 0.015 <= min(rtt)
    assert abs(statistics.median(rtt) - 0.020) < 0.003
    assert max(rtt) < 0.060
    # (the jitter spreads them: not all within 1 ms of each other)
    assert max(rtt) - min(rtt) > 0.002


def test_jitter_never_reorders_a_stream(echo):
    with Relay(("127.0.0.1", 0), echo, up=Faults(0.010, 0.010),
               down=Faults(0.010, 0.010)) as relay, \
            socket.create_connection(("127.0.0.1", relay.port)) as c:
        c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sent = b"".join(k.to_bytes(4, "big") for k in range(2000))
        for k in range(0, len(sent), 40):  # many small chunks, each drawn its own jitter
            c.sendall(sent[k:k + 40])
            time.sleep(0.0005)
        got = b""
        c.settimeout(10)
        while len(got) < len(sent):
            got += c.recv(65536)
    assert got == sent


def test_a_lost_chunk_is_late_by_one_rto_and_so_are_those_behind_it():
    import random

    s = Shaper(Faults(delay_s=0.02, loss=1.0, rto_s=0.2), random.Random(1))
    assert s.due(0.0) == pytest.approx(0.22)
    s.faults.loss = 0.0
    assert s.due(0.001) == pytest.approx(0.22)  # behind the lost one: it waits
    assert s.due(0.5) == pytest.approx(0.52)
    assert s.lost == 1 and s.chunks == 3


def test_two_percent_loss_costs_about_two_percent_of_round_trips_an_rto(echo):
    with Relay(("127.0.0.1", 0), echo, up=Faults(loss=0.02, rto_s=0.05), seed=3) as relay:
        rtt = _round_trips(relay.port, 400, gap_s=0.0)
        late = sum(r > 0.04 for r in rtt)
        assert relay.stats.lost == late  # one chunk a ping: each loss one late ping
    assert 2 <= late <= 20  # binomial(400, 0.02): mean 8


def test_a_partition_holds_the_bytes_and_delivers_them_when_it_heals(echo):
    with Relay(("127.0.0.1", 0), echo) as relay, \
            socket.create_connection(("127.0.0.1", relay.port)) as c:
        c.sendall(b"a")
        assert c.recv(1) == b"a"
        relay.set_partitioned(True)
        c.sendall(b"bc")
        c.settimeout(0.5)
        with pytest.raises(TimeoutError):
            c.recv(2)
        relay.set_partitioned(False)
        c.settimeout(5)
        got = b""
        while len(got) < 2:
            got += c.recv(2)
        assert got == b"bc"


def test_faults_refuse_what_cannot_be():
    with pytest.raises(ValueError, match="jitter_s"):
        Faults(delay_s=0.001, jitter_s=0.002)
    with pytest.raises(ValueError, match="loss"):
        Faults(loss=1.5)
