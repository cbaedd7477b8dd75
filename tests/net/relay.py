"""A fault-injecting TCP relay: delay, jitter, loss and partitions between two addresses.

The kernel here has no ``netem`` (``notes/machine-and-peers.md``), so the faults of a
real link are made in user space: the relay accepts TCP connections on ``listen`` and
opens one to ``target`` for each, and copies the bytes both ways through a
:class:`Shaper` per direction.

What a shaper does to a chunk of bytes (one ``read`` of the socket, which holds one or
more of Zenoh's batches):

- **delay and jitter**: the chunk is written ``delay_s + U(-jitter_s, +jitter_s)`` after
  it was read, but never before the chunk before it: a TCP stream keeps its byte order,
  so jitter delays a chunk and never reorders one (``due_k = max(due_{k-1}, read_k +
  delay + u_k)``);
- **loss**: with probability ``loss``, a chunk is late by one more ``rto_s`` (the
  retransmission a lost segment costs TCP; Linux's least RTO is 200 ms). Dropping the
  bytes would corrupt the stream: over TCP a lost packet is only ever a delay, and the
  chunks behind it wait too (head-of-line blocking);
- **partition** (:attr:`Shaper.partitioned`): nothing is written while it is set; the
  chunks wait in order and go out when it clears (what TCP does across a short outage,
  without its backoff). The namespace tests partition by setting a veth link down,
  which is the real thing; this switch is for tests of the relay itself.

Zenoh runs on TCP in this project (every endpoint is ``tcp/...``), so there is no UDP
forwarder: a lost datagram would be a lost message, which Zenoh's TCP links never see.

The relay runs an asyncio loop on a thread of its own (:class:`Relay` is a context
manager), so a test or a docs script changes its faults from its own thread.
"""

from __future__ import annotations

import asyncio
import contextlib
import random
import threading
import time
from dataclasses import dataclass

READ_BYTES = 65536  # the most a chunk holds [bytes]


@dataclass
class Faults:
    """One direction's faults; change the fields while the relay runs."""

    delay_s: float = 0.0  # added to every chunk [s]
    jitter_s: float = 0.0  # uniform in +-jitter_s on top of the delay [s]
    loss: float = 0.0  # probability that a chunk is "lost" (late by rto_s) [0..1]
    rto_s: float = 0.2  # the retransmission a lost chunk costs [s]
    partitioned: bool = False  # hold every chunk until cleared

    def __post_init__(self) -> None:
        if self.delay_s < 0 or self.jitter_s < 0 or self.rto_s < 0:
            raise ValueError(f"delay_s, jitter_s and rto_s must be >= 0, got {self}")
        if self.jitter_s > self.delay_s:
            raise ValueError(f"jitter_s ({self.jitter_s}) above delay_s ({self.delay_s}) "
                             "would deliver before the bytes came")
        if not 0.0 <= self.loss <= 1.0:
            raise ValueError(f"loss: expected a probability, got {self.loss}")


class Shaper:
    """When each chunk of one direction of one stream goes out (see the module)."""

    def __init__(self, faults: Faults, rng: random.Random) -> None:
        self.faults, self.rng = faults, rng
        self._last_due = 0.0
        self.chunks = 0  # chunks shaped
        self.lost = 0  # of them "lost" (late by one RTO)

    def due(self, now: float) -> float:
        """When a chunk read at ``now`` [s, monotonic] is written."""
        f = self.faults
        extra = f.delay_s + (self.rng.uniform(-f.jitter_s, f.jitter_s) if f.jitter_s else 0.0)
        self.chunks += 1
        if f.loss and self.rng.random() < f.loss:
            extra += f.rto_s
            self.lost += 1
        self._last_due = max(self._last_due, now + extra)
        return self._last_due


@dataclass
class RelayStats:
    """What the relay did, over every connection so far."""

    connections: int = 0  # accepted
    chunks: int = 0  # shaped, both directions
    lost: int = 0  # of them late by one RTO
    bytes: int = 0  # forwarded, both directions


class Relay:
    """Forward TCP from ``listen`` to ``target`` through :class:`Faults` per direction:
    ``up`` from the connecting side to the target, ``down`` back.

    Args:
        listen: (host, port) to accept on; port 0 picks a free one (see :attr:`port`).
        target: (host, port) to connect each accepted stream to.
        up, down: the faults of each direction (default none); shared by every
            connection, and read afresh for every chunk.
        seed: of the jitter and loss draws.
    """

    def __init__(self, listen: tuple[str, int], target: tuple[str, int],
                 up: Faults | None = None, down: Faults | None = None, seed: int = 0) -> None:
        self.listen, self.target = listen, target
        self.up, self.down = up or Faults(), down or Faults()
        self.stats = RelayStats()
        self._rng = random.Random(seed)
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._loop.run_forever, daemon=True,
                                        name=f"relay {listen}")
        self._server: asyncio.base_events.Server | None = None
        self._tasks: set[asyncio.Task] = set()
        self._changed: asyncio.Event | None = None
        self.port = listen[1]

    # ------------------------------------------------------------------ life
    def start(self) -> Relay:
        self._thread.start()
        fut = asyncio.run_coroutine_threadsafe(self._serve(), self._loop)
        self.port = fut.result(timeout=10)
        return self

    def close(self) -> None:
        if not self._thread.is_alive():
            return
        asyncio.run_coroutine_threadsafe(self._shutdown(), self._loop).result(timeout=10)
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(timeout=10)
        self._loop.close()

    def __enter__(self) -> Relay:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def set_partitioned(self, on: bool) -> None:
        """Hold (True) or release (False) both directions of every stream."""
        self.up.partitioned = self.down.partitioned = on
        if self._changed is not None:
            self._loop.call_soon_threadsafe(self._changed.set)

    # ------------------------------------------------------------------ the loop
    async def _serve(self) -> int:
        self._changed = asyncio.Event()
        self._server = await asyncio.start_server(self._accept, *self.listen)
        return self._server.sockets[0].getsockname()[1]

    async def _shutdown(self) -> None:
        if self._server is not None:
            self._server.close()
        for t in list(self._tasks):
            t.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)

    async def _accept(self, r_in: asyncio.StreamReader, w_in: asyncio.StreamWriter) -> None:
        self.stats.connections += 1
        try:
            r_out, w_out = await asyncio.open_connection(*self.target)
        except OSError:
            w_in.close()
            return
        for reader, writer, faults in ((r_in, w_out, self.up), (r_out, w_in, self.down)):
            task = asyncio.ensure_future(self._pump(reader, writer, faults))
            self._tasks.add(task)
            task.add_done_callback(self._tasks.discard)

    async def _pump(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter,
                    faults: Faults) -> None:
        """Read chunks as they come; a second task writes each at its due time."""
        shaper = Shaper(faults, random.Random(self._rng.random()))
        queue: asyncio.Queue[tuple[float, bytes] | None] = asyncio.Queue()
        writing = asyncio.ensure_future(self._write(queue, writer, faults))
        self._tasks.add(writing)
        writing.add_done_callback(self._tasks.discard)
        try:
            while chunk := await reader.read(READ_BYTES):
                lost = shaper.lost
                await queue.put((shaper.due(time.monotonic()), chunk))
                self.stats.chunks += 1
                self.stats.lost += shaper.lost - lost
        except (ConnectionError, OSError):
            pass
        finally:
            await queue.put(None)

    async def _write(self, queue: asyncio.Queue[tuple[float, bytes] | None],
                     writer: asyncio.StreamWriter, faults: Faults) -> None:
        try:
            while (item := await queue.get()) is not None:
                due, chunk = item
                while faults.partitioned:
                    assert self._changed is not None
                    self._changed.clear()
                    with contextlib.suppress(asyncio.TimeoutError):
                        await asyncio.wait_for(self._changed.wait(), 0.05)
                wait = due - time.monotonic()
                if wait > 0:
                    await asyncio.sleep(wait)
                writer.write(chunk)
                self.stats.bytes += len(chunk)
                await writer.drain()
        except (ConnectionError, OSError):
            pass
        finally:
            writer.close()


def main(argv: list[str] | None = None) -> None:
    """``python tests/net/relay.py --listen H:P --to H:P [--delay-ms ...]``: run one
    relay until Ctrl-C (to put it inside a namespace with ``ip netns exec``)."""
    import argparse

    def addr(text: str) -> tuple[str, int]:
        host, _, port = text.rpartition(":")
        return host, int(port)

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--listen", type=addr, required=True)
    p.add_argument("--to", type=addr, required=True)
    p.add_argument("--delay-ms", type=float, default=0.0, help="each direction [ms]")
    p.add_argument("--jitter-ms", type=float, default=0.0)
    p.add_argument("--loss", type=float, default=0.0)
    ns = p.parse_args(argv)
    f = dict(delay_s=ns.delay_ms / 1e3, jitter_s=ns.jitter_ms / 1e3, loss=ns.loss)
    with Relay(ns.listen, ns.to, Faults(**f), Faults(**f)) as relay:
        print(f"relay {ns.listen[0]}:{relay.port} -> {ns.to[0]}:{ns.to[1]}", flush=True)
        with contextlib.suppress(KeyboardInterrupt):
            threading.Event().wait()


if __name__ == "__main__":
    main()
