"""The weak-link relay: pacing, delay, loss and queue drops; real UDP through it both ways."""

from __future__ import annotations

import asyncio
import random

from server.bench.weaklink import (
    Direction,
    ImpairedRelay,
    ShapingTcpProxy,
    StreamDirection,
    server_candidate,
    through_relay,
)
from tests.util import MS

WAIT_S = 5000 * MS


def test_pacing_delay_and_queue_drops() -> None:
    d = Direction(rate_bps=1e6, delay_s=0.1, loss=0.0, queue_bytes=3000, rng=random.Random(1))
    assert d.schedule(0.0, 1250) == 0.01 + 0.1  # 10 ms on the wire at 1 Mbit/s, then 100 ms
    assert d.schedule(0.0, 1250) == 0.02 + 0.1  # waits behind the first
    assert d.schedule(0.0, 1250) is None  # 2500 bytes queued + 1250 > 3000: dropped
    assert (d.sent, d.dropped_queue) == (2, 1)
    assert d.schedule(1.0, 100) == 1.0 + 100 * 8 / 1e6 + 0.1  # an idle link starts now


def test_loss_is_seeded_and_about_the_rate() -> None:
    a = Direction(1e9, 0.0, 0.02, 10**9, random.Random(7))
    b = Direction(1e9, 0.0, 0.02, 10**9, random.Random(7))
    got_a = [a.schedule(i * 1e-3, 100) is None for i in range(5000)]
    got_b = [b.schedule(i * 1e-3, 100) is None for i in range(5000)]
    assert got_a == got_b
    assert 0.01 < sum(got_a) / len(got_a) < 0.03


def test_sdp_candidates_are_replaced_by_the_relay() -> None:
    sdp = (
        "v=0\r\nm=video 5 UDP/TLS/RTP/SAVPF 97\r\n"
        "a=candidate:a 1 udp 2130706431 fd00::2 40000 typ host\r\n"
        "a=candidate:b 1 udp 2130706431 192.0.2.2 40001 typ host\r\n"
        "a=end-of-candidates\r\n"
    )
    assert server_candidate(sdp) == ("192.0.2.2", 40001)
    assert through_relay(sdp, 5555) == (
        "v=0\r\nm=video 5 UDP/TLS/RTP/SAVPF 97\r\n"
        "a=candidate:1 1 udp 2130706431 127.0.0.1 5555 typ host\r\n"
        "a=end-of-candidates\r\n"
    )


async def test_datagrams_cross_the_relay_both_ways() -> None:
    loop = asyncio.get_running_loop()
    got_server: asyncio.Queue[bytes] = asyncio.Queue()
    got_client: asyncio.Queue[bytes] = asyncio.Queue()

    class Echo(asyncio.DatagramProtocol):
        def connection_made(self, transport: asyncio.BaseTransport) -> None:
            self.t = transport

        def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
            got_server.put_nowait(data)
            self.t.sendto(b"re:" + data, addr)  # type: ignore[attr-defined]

    class Client(asyncio.DatagramProtocol):
        def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
            got_client.put_nowait(data)

    server_t, _ = await loop.create_datagram_endpoint(Echo, local_addr=("127.0.0.1", 0))
    target = server_t.get_extra_info("sockname")[:2]
    relay, port = await ImpairedRelay.start(target, rate_bps=1e7, delay_s=0.005, loss=0.0)
    client_t, _ = await loop.create_datagram_endpoint(Client, remote_addr=("127.0.0.1", port))
    try:
        for i in range(3):
            client_t.sendto(b"p%d" % i)
        assert [await asyncio.wait_for(got_server.get(), WAIT_S) for _ in range(3)] == [b"p0", b"p1", b"p2"]
        assert [await asyncio.wait_for(got_client.get(), WAIT_S) for _ in range(3)] == [
            b"re:p0",
            b"re:p1",
            b"re:p2",
        ]
        assert (relay.up.sent, relay.down.sent) == (3, 3)
    finally:
        client_t.close()
        relay.close()
        server_t.close()


def test_stream_pacing_delay_and_loss_stalls_keep_the_bytes_in_order() -> None:
    class Lossy(random.Random):
        def __init__(self, draws: list[float]) -> None:
            super().__init__(0)
            self.draws = draws

        def random(self) -> float:
            return self.draws.pop(0)

    # The second segment is "lost": it comes one round trip (0.2 s) late, the third waits for it.
    d = StreamDirection(1e6, 0.1, 0.02, 0.2, 64 * 1024, Lossy([0.5, 0.01, 0.5]))
    first = d.schedule(0.0, 1250)
    second = d.schedule(0.0, 1250)
    third = d.schedule(0.0, 1250)
    assert first == 0.01 + 0.1  # 10 ms on the wire at 1 Mbit/s, then 100 ms
    assert second == 0.02 + 0.1 + 0.2
    assert third == second  # head-of-line: nothing overtakes the retransmission
    assert (d.stalls, d.segments, d.bytes) == (1, 3, 3750)
    assert d.backlog_bytes(0.0) == 3750 and d.backlog_bytes(1.0) == 0


async def test_bytes_cross_the_tcp_proxy_both_ways_in_order_and_late() -> None:
    async def echo(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        while data := await reader.read(65536):
            writer.write(data.upper())
            await writer.drain()
        writer.close()

    server = await asyncio.start_server(echo, "127.0.0.1", 0)
    target = server.sockets[0].getsockname()[:2]
    proxy = ShapingTcpProxy(target, rate_bps=8e6, delay_s=0.02, loss=0.05, seed=3)
    port = await proxy.start()
    try:
        reader, writer = await asyncio.open_connection("127.0.0.1", port)
        payload = bytes(range(97, 123)) * 4000  # 104 kB: about 70 segments, a few stalled
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        writer.write(payload)
        await writer.drain()
        got = await asyncio.wait_for(reader.readexactly(len(payload)), WAIT_S)
        elapsed = loop.time() - t0
        assert got == payload.upper()
        # The echo overlaps the upload, so at least: one pass over the 8 Mbit/s link (0.1 s)
        # and the 20 ms delay each way.
        assert elapsed >= len(payload) * 8 / 8e6 + 0.04
        up, down = proxy.directions[0]
        assert up.bytes == down.bytes == len(payload)
        assert up.stalls + down.stalls > 0
        writer.close()
    finally:
        await proxy.close()
        server.close()
