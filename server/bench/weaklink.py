"""User-space weak links for the video benchmark: an impairing UDP relay (WebRTC) and a
shaping TCP proxy (the JPEG lane over the console's websocket), on loopback.

This kernel has no ``netem``, so the WebRTC media is routed through :class:`ImpairedRelay`:
the benchmark rewrites the server's SDP answer in the browser so that its only ICE
candidate is the relay (``127.0.0.1:<relay port>``, see :func:`through_relay`); the relay
forwards each datagram to the server's real candidate and the replies back to the
browser, and in both directions it

* drops each datagram with probability ``loss`` (seeded, so runs repeat),
* holds it ``delay_s`` (one-way),
* and paces it through a token bucket of ``rate_bps`` with a ``queue_bytes`` drop-tail
  queue (what a slow radio link with a small buffer does).

The server sees the relay's address as the browser's (a peer-reflexive candidate), so ICE,
DTLS, SRTP and RTCP (REMB, NACK, PLI) all cross the impaired link.
"""

from __future__ import annotations

import asyncio
import contextlib
import random
from dataclasses import dataclass
from typing import Any


@dataclass
class Direction:
    """One direction of the link: its pacing state and counters."""

    rate_bps: float
    delay_s: float
    loss: float
    queue_bytes: int
    rng: random.Random
    busy_until: float = 0.0
    queued_bytes: int = 0
    sent: int = 0
    dropped_loss: int = 0
    dropped_queue: int = 0

    def schedule(self, now: float, size: int) -> float | None:
        """When the datagram leaves the far end, or None when it is lost or the queue is full."""
        if self.rng.random() < self.loss:
            self.dropped_loss += 1
            return None
        backlog_bytes = max(0.0, self.busy_until - now) * self.rate_bps / 8
        if backlog_bytes + size > self.queue_bytes:
            self.dropped_queue += 1
            return None
        start = max(now, self.busy_until)
        self.busy_until = start + size * 8 / self.rate_bps
        self.sent += 1
        return self.busy_until + self.delay_s


class ImpairedRelay(asyncio.DatagramProtocol):
    """Relays between the first peer that writes (the browser) and ``target`` (the server)."""

    def __init__(
        self,
        target: tuple[str, int],
        rate_bps: float = 1e6,
        delay_s: float = 0.1,
        loss: float = 0.02,
        queue_bytes: int = 64 * 1024,
        seed: int = 1,
    ) -> None:
        rng = random.Random(seed)
        self.target = target
        self.up = Direction(rate_bps, delay_s, loss, queue_bytes, rng)  # browser -> server
        self.down = Direction(rate_bps, delay_s, loss, queue_bytes, rng)  # server -> browser
        self.browser: tuple[str, int] | None = None
        self.transport: asyncio.DatagramTransport | None = None
        self._loop: asyncio.AbstractEventLoop | None = None

    @classmethod
    async def start(cls, target: tuple[str, int], **kw: Any) -> tuple[ImpairedRelay, int]:
        loop = asyncio.get_running_loop()
        transport, relay = await loop.create_datagram_endpoint(
            lambda: cls(target, **kw), local_addr=("0.0.0.0", 0)
        )
        relay._loop = loop
        return relay, int(transport.get_extra_info("sockname")[1])

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        if (addr[0], addr[1]) == self.target:
            if self.browser is not None:
                self._forward(self.down, data, self.browser)
            return
        self.browser = addr
        self._forward(self.up, data, self.target)

    def _forward(self, d: Direction, data: bytes, to: tuple[str, int]) -> None:
        loop = self._loop or asyncio.get_running_loop()
        at = d.schedule(loop.time(), len(data))
        if at is not None:
            loop.call_at(at, self._send, data, to)

    def _send(self, data: bytes, to: tuple[str, int]) -> None:
        if self.transport is not None:
            self.transport.sendto(data, to)

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()


def server_candidate(sdp: str) -> tuple[str, int]:
    """The first IPv4 UDP host candidate of an SDP (the server's media address)."""
    for line in sdp.splitlines():
        if line.startswith("a=candidate:"):
            parts = line.split()
            if parts[2].lower() == "udp" and parts[7] == "host" and ":" not in parts[4]:
                return parts[4], int(parts[5])
    raise ValueError("the answer has no IPv4 UDP host candidate")


def through_relay(sdp: str, port: int) -> str:
    """The SDP with its candidates replaced by the one relay candidate on loopback."""
    out, done = [], False
    for line in sdp.split("\r\n"):
        if line.startswith("a=candidate:"):
            if not done:
                out.append(f"a=candidate:1 1 udp 2130706431 127.0.0.1 {port} typ host")
                done = True
            continue
        out.append(line)
    return "\r\n".join(out)


# ---------------------------------------------------------------------- the TCP weak link
#: A TCP segment's payload on a 1500-byte MTU (what one lost packet holds up).
SEGMENT_BYTES = 1448


@dataclass
class StreamDirection:
    """One direction of the shaped TCP link: pacing, delay, loss stalls, counters.

    TCP cannot lose bytes, so loss is emulated as what it does to the byte stream: each
    ``SEGMENT_BYTES`` segment is, with probability ``loss``, retransmitted, i.e. delivered
    ``stall_s`` (one round trip, a fast retransmit) later, and everything behind it waits
    for it (head-of-line blocking). Not emulated: the sender's congestion window halving.
    """

    rate_bps: float
    delay_s: float
    loss: float
    stall_s: float
    queue_bytes: int
    rng: random.Random
    busy_until: float = 0.0
    last_delivery: float = 0.0
    bytes: int = 0
    segments: int = 0
    stalls: int = 0
    backpressure_s: float = 0.0

    def backlog_bytes(self, now: float) -> float:
        return max(0.0, self.busy_until - now) * self.rate_bps / 8

    def schedule(self, now: float, size: int) -> float:
        """When a segment of ``size`` bytes read at ``now`` reaches the far end (in order)."""
        start = max(now, self.busy_until)
        self.busy_until = start + size * 8 / self.rate_bps
        at = self.busy_until + self.delay_s
        if self.rng.random() < self.loss:
            at += self.stall_s
            self.stalls += 1
        at = max(at, self.last_delivery)  # in order: nothing overtakes a stalled segment
        self.last_delivery = at
        self.bytes += size
        self.segments += 1
        return at


class ShapingTcpProxy:
    """A user-space weak link for TCP (HTTP and the console's websocket): listens on
    loopback, connects each client to ``target`` and shapes both directions with
    :class:`StreamDirection` (default 1 Mbit/s, 100 ms one way, 2 % of segments stalled one
    round trip, a 64 kB link queue). When the link queue is full the proxy stops reading,
    so the sender sees TCP backpressure as from a slow radio link."""

    def __init__(
        self,
        target: tuple[str, int],
        rate_bps: float = 1e6,
        delay_s: float = 0.1,
        loss: float = 0.02,
        queue_bytes: int = 64 * 1024,
        seed: int = 1,
    ) -> None:
        self.target = target
        self._kw = {"rate_bps": rate_bps, "delay_s": delay_s, "loss": loss, "queue_bytes": queue_bytes}
        self._rng = random.Random(seed)
        self.directions: list[tuple[StreamDirection, StreamDirection]] = []  # (up, down) per connection
        self._server: asyncio.Server | None = None
        self._tasks: set[asyncio.Task[None]] = set()

    def _direction(self) -> StreamDirection:
        kw = self._kw
        return StreamDirection(
            kw["rate_bps"], kw["delay_s"], kw["loss"], 2 * kw["delay_s"], int(kw["queue_bytes"]), self._rng
        )

    async def start(self) -> int:
        """Listen on a free loopback port; returns it."""
        self._server = await asyncio.start_server(self._accept, "127.0.0.1", 0)
        return int(self._server.sockets[0].getsockname()[1])

    async def close(self) -> None:
        if self._server is not None:
            self._server.close()
        for t in list(self._tasks):
            t.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)

    async def _accept(self, c_reader: asyncio.StreamReader, c_writer: asyncio.StreamWriter) -> None:
        try:
            s_reader, s_writer = await asyncio.open_connection(*self.target)
        except OSError:
            c_writer.close()
            return
        up, down = self._direction(), self._direction()
        self.directions.append((up, down))
        for src, dst, d in ((c_reader, s_writer, up), (s_reader, c_writer, down)):
            task = asyncio.create_task(self._pipe(src, dst, d))
            self._tasks.add(task)
            task.add_done_callback(self._tasks.discard)

    async def _pipe(self, src: asyncio.StreamReader, dst: asyncio.StreamWriter, d: StreamDirection) -> None:
        loop = asyncio.get_running_loop()
        due: asyncio.Queue[tuple[float, bytes]] = asyncio.Queue()

        async def deliver() -> None:
            while True:
                at, data = await due.get()
                if not data:
                    break
                wait = at - loop.time()
                if wait > 0:
                    await asyncio.sleep(wait)
                dst.write(data)
                await dst.drain()

        writer = asyncio.create_task(deliver())
        try:
            while True:
                over = d.backlog_bytes(loop.time()) - d.queue_bytes
                if over > 0:  # the link queue is full: stop reading (TCP backpressure)
                    pause = over * 8 / d.rate_bps
                    d.backpressure_s += pause
                    await asyncio.sleep(pause)
                data = await src.read(SEGMENT_BYTES)
                if not data:
                    break
                due.put_nowait((d.schedule(loop.time(), len(data)), data))
            due.put_nowait((0.0, b""))
            await writer
        except (ConnectionError, asyncio.CancelledError):
            writer.cancel()
        finally:
            with contextlib.suppress(Exception):
                dst.close()
