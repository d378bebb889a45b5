"""Transports by URL and the emulator hosts, over real ptys and loopback TCP."""

from __future__ import annotations

import asyncio
import os
from pathlib import Path

import pytest

from drivers.errors import DeviceDisconnected
from drivers.io.emulator_host import PtyHost, TcpHost, parse_listen, serve
from drivers.io.transport import Transport, open_transport, parse_url
from tests.util import MS, free_port


class Upper:
    """Answers each received chunk upper-cased; emits b"T<n>" every tick when armed."""

    def __init__(self, period_ns: int = 0) -> None:
        self.period_ns = period_ns
        self.next_ns: int | None = None
        self.sent = 0
        self.resets = 0
        self.received = bytearray()

    def receive(self, data: bytes) -> bytes:
        self.received += data
        return data.upper()

    def poll(self, now_ns: int) -> bytes:
        if not self.period_ns:
            return b""
        if self.next_ns is None:
            self.next_ns = now_ns
        if now_ns < self.next_ns:
            return b""
        self.next_ns += self.period_ns
        self.sent += 1
        return b"T%d;" % self.sent

    def next_deadline_ns(self) -> int | None:
        return self.next_ns

    def reset(self) -> None:
        self.resets += 1


async def read_exactly(transport: Transport, n: int) -> bytes:
    out = bytearray()
    while len(out) < n:
        out += await asyncio.wait_for(transport.read(n - len(out)), 2000 * MS)
    return bytes(out)


def test_parse_url_forms() -> None:
    assert parse_url("/dev/ttyACM0").path == "/dev/ttyACM0"
    assert parse_url("/dev/ttyACM0").baud is None
    u = parse_url("/dev/ttyUSB0?baud=19200")
    assert (u.kind, u.path, u.baud) == ("serial", "/dev/ttyUSB0", 19200)
    u = parse_url("serial:///dev/ttyUSB0?baud=115200")
    assert (u.kind, u.path, u.baud) == ("serial", "/dev/ttyUSB0", 115200)
    u = parse_url("socket://127.0.0.1:10940")
    assert (u.kind, u.host, u.port) == ("socket", "127.0.0.1", 10940)


@pytest.mark.parametrize(
    ("url", "reason"),
    [
        ("socket://127.0.0.1", "host and port"),
        ("rfc2217://x:1", "unsupported"),
        ("/dev/ttyUSB0?baud=fast", "integer"),
        ("/dev/ttyUSB0?baud=-5", "positive"),
        ("/dev/ttyUSB0?speed=5", "unknown"),
        ("serial://", "no device path"),
    ],
)
def test_parse_url_rejects_with_reason(url: str, reason: str) -> None:
    with pytest.raises(ValueError, match=reason):
        parse_url(url)


async def test_missing_device_names_the_cause(tmp_path: Path) -> None:
    with pytest.raises(DeviceDisconnected, match="no such device"):
        await open_transport(str(tmp_path / "ttyNOPE"))


async def test_refused_connection_names_the_cause() -> None:
    with pytest.raises(DeviceDisconnected, match="refused"):
        await open_transport(f"socket://127.0.0.1:{free_port()}")


async def test_pty_round_trip_and_spontaneous_output() -> None:
    emu = Upper()
    async with PtyHost(emu) as host:
        t = await open_transport(f"{host.path}?baud=19200")
        try:
            await t.set_baud(115200)  # accepted and ignored on a pty
            await t.write(b"hello\n")
            assert await read_exactly(t, 6) == b"HELLO\n"
            big = bytes(range(256)) * 64  # bigger than one kernel pty buffer round
            await t.write(big)
            assert await read_exactly(t, len(big)) == big.upper()
            emu.period_ns = 1_000_000
            got = await read_exactly(t, 9)
            assert got.startswith(b"T1;T2;T3;")
        finally:
            await t.close()
        with pytest.raises(DeviceDisconnected, match="closed"):
            await t.read()


async def test_pty_drop_fails_reader_and_restore_via_link(tmp_path: Path) -> None:
    emu = Upper()
    link = tmp_path / "ttyLASER"
    async with PtyHost(emu, link=link) as host:
        assert host.path == str(link)
        t = await open_transport(host.path)
        pending = asyncio.create_task(t.read())
        await asyncio.sleep(0)
        host.drop()
        assert not host.connected
        with pytest.raises(DeviceDisconnected, match=r"I/O error|end of file"):
            await asyncio.wait_for(pending, 2000 * MS)
        await t.close()
        with pytest.raises(DeviceDisconnected):
            await open_transport(host.path)
        host.restore()
        assert host.connected and emu.resets == 1
        assert os.readlink(link) == host.slave_path
        t2 = await open_transport(host.path)
        try:
            await t2.write(b"again")
            assert await read_exactly(t2, 5) == b"AGAIN"
        finally:
            await t2.close()
    assert not link.exists()


async def test_pty_output_is_bounded_when_nobody_reads() -> None:
    emu = Upper()
    async with PtyHost(emu, max_pending_bytes=4096) as host:
        t = await open_transport(host.path)
        try:
            await t.write(b"x" * 200_000)  # the reply has nowhere to go
            for _ in range(50):
                if host.dropped_bytes:
                    break
                await asyncio.sleep(10 * MS)
            assert host.dropped_bytes > 0
            assert len(emu.received) > 0
        finally:
            await t.close()


async def test_tcp_many_clients_drop_and_restore() -> None:
    emu = Upper()
    async with TcpHost(emu) as host:
        assert host.url.startswith("socket://127.0.0.1:")
        a = await open_transport(host.url)
        b = await open_transport(host.url)
        await a.write(b"abc")
        assert await read_exactly(a, 3) == b"ABC"
        emu.period_ns = 1_000_000
        assert (await read_exactly(b, 3)).startswith(b"T")
        emu.period_ns = 0
        host.drop()
        for t in (a, b):
            with pytest.raises(DeviceDisconnected):
                while True:
                    await asyncio.wait_for(t.read(), 2000 * MS)
            await t.close()
        port = host.port
        host.restore()
        for _ in range(100):
            if host.serving:
                break
            await asyncio.sleep(5 * MS)
        assert host.port == port and emu.resets == 1
        c = await open_transport(host.url)
        try:
            await c.write(b"z")
            assert await read_exactly(c, 1) == b"Z"
        finally:
            await c.close()


def test_parse_listen() -> None:
    assert parse_listen("tcp://127.0.0.1:9000") == ("127.0.0.1", 9000)
    assert parse_listen("127.0.0.1:0") == ("127.0.0.1", 0)
    with pytest.raises(ValueError, match="tcp://HOST:PORT"):
        parse_listen("tcp://127.0.0.1")


@pytest.mark.parametrize("use_pty", [True, False])
async def test_serve_prints_where_it_listens(use_pty: bool, capsys: pytest.CaptureFixture[str]) -> None:
    where: asyncio.Future[str] = asyncio.get_running_loop().create_future()
    task = asyncio.create_task(
        serve(Upper(), pty=use_pty, listen=None if use_pty else "tcp://127.0.0.1:0", ready=where.set_result)
    )
    url = await asyncio.wait_for(where, 2000 * MS)
    t = await open_transport(url)
    try:
        await t.write(b"q")
        assert await read_exactly(t, 1) == b"Q"
    finally:
        await t.close()
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
    assert capsys.readouterr().out == f"listening on {url}\n"
    assert url.startswith("/dev/pts/" if use_pty else "socket://127.0.0.1:")


async def test_serial_scheme_and_write_after_unplug() -> None:
    async with PtyHost(Upper()) as host:
        t = await open_transport(f"serial://{host.path}?baud=115200")
        try:
            await t.write(b"ok")
            assert await read_exactly(t, 2) == b"OK"
            host.drop()
            with pytest.raises(DeviceDisconnected, match=r"I/O error|end of file"):
                for _ in range(100):  # the first write may still land in the kernel buffer
                    await t.write(b"x" * 1024)
                    await asyncio.wait_for(t.read(), 2000 * MS)
        finally:
            await t.close()
