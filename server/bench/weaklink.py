"""A user-space weak link for the video benchmark: an impairing UDP relay on loopback.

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
