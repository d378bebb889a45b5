"""Byte relays that put a TCP service (e.g. a pymodbus RTU server) behind a pty or a port.

pymodbus opens serial ports with ``exclusive=True``, so a server and a client cannot share
one pty path. Instead the emulator's pymodbus server listens on loopback TCP (still RTU
framing) and a relay carries the bytes between that and what the driver opens:

* :class:`PtyRelay`: a pty whose slave path the client opens; we hold the master and keep
  the slave fd open so the master never sees EIO between clients.
* :class:`TcpRelay`: a TCP listener (``socket://127.0.0.1:PORT``), one upstream
  connection per client.

Both have ``stalled``: while True every byte in either direction is discarded, as when a
PLC hangs or the RS-485 line is cut (the driver sees timeouts, not a vanished port), and
``tap``: an optional callback that sees the bytes on the wire (tests, traces) and may
replace them (line noise injection).
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import tty
from collections.abc import Callable

#: ``tap(direction, data)`` sees every relayed chunk (direction ``to_device`` / ``from_device``);
#: if it returns bytes, those are relayed instead.
Tap = Callable[[str, bytes], bytes | None]


def _tapped(tap: Tap, direction: str, data: bytes) -> bytes:
    replaced = tap(direction, data)
    return data if replaced is None else replaced


#: Bound on bytes queued towards a pty client that does not read.
MAX_PENDING_BYTES = 1 << 16


class PtyRelay:
    """Relay between a new pty and ``upstream_host:upstream_port``.

    Call ``await start()`` before reading :attr:`path`.
    """

    def __init__(self, upstream_host: str, upstream_port: int) -> None:
        self.upstream = (upstream_host, upstream_port)
        self.stalled = False
        self.tap: Tap | None = None
        self.dropped_bytes = 0
        self._master: int | None = None
        self._slave: int | None = None
        self.path = ""
        self._writer: asyncio.StreamWriter | None = None
        self._task: asyncio.Task[None] | None = None
        self._pending = bytearray()

    async def start(self) -> None:
        """Open the pty and the upstream connection."""
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        self.path = os.ttyname(slave)
        reader, self._writer = await asyncio.open_connection(*self.upstream)
        loop = asyncio.get_running_loop()
        loop.add_reader(master, self._from_pty)
        self._task = asyncio.create_task(self._from_upstream(reader))

    def _from_pty(self) -> None:
        assert self._master is not None
        try:
            data = os.read(self._master, 4096)
        except BlockingIOError:
            return
        except OSError:
            return  # no client on the slave right now; we keep our own slave fd open
        if self.stalled:
            self.dropped_bytes += len(data)
        elif self._writer is not None:
            if self.tap is not None:
                data = _tapped(self.tap, "to_device", data)
            self._writer.write(data)

    async def _from_upstream(self, reader: asyncio.StreamReader) -> None:
        while True:
            data = await reader.read(4096)
            if not data:
                return
            if self.stalled:
                self.dropped_bytes += len(data)
                continue
            if self.tap is not None:
                data = _tapped(self.tap, "from_device", data)
            self._write_pty(data)

    def _write_pty(self, data: bytes) -> None:
        if self._master is None:
            return
        self._pending += data
        if len(self._pending) > MAX_PENDING_BYTES:
            self.dropped_bytes += len(self._pending)
            self._pending.clear()
            return
        try:
            sent = os.write(self._master, self._pending)
        except (BlockingIOError, OSError):
            sent = 0
        del self._pending[:sent]
        if self._pending:
            asyncio.get_running_loop().call_later(0.001, self._write_pty, b"")

    async def close(self) -> None:
        """Close the pty and the upstream connection."""
        if self._master is not None:
            asyncio.get_running_loop().remove_reader(self._master)
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
        if self._writer is not None:
            self._writer.close()
            with contextlib.suppress(OSError):
                await self._writer.wait_closed()
        for fd in (self._master, self._slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = None
        self._writer = self._task = None


class TcpRelay:
    """A TCP listener relaying each client to its own upstream connection."""

    def __init__(
        self, upstream_host: str, upstream_port: int, host: str = "127.0.0.1", port: int = 0
    ) -> None:
        self.upstream = (upstream_host, upstream_port)
        self.host = host
        self.port = port
        self.stalled = False
        self.tap: Tap | None = None
        self.dropped_bytes = 0
        self._server: asyncio.Server | None = None
        self._tasks: set[asyncio.Task[None]] = set()
        self._writers: set[asyncio.StreamWriter] = set()

    @property
    def url(self) -> str:
        """``socket://HOST:PORT`` once started."""
        return f"socket://{self.host}:{self.port}"

    async def start(self) -> None:
        """Start listening."""
        self._server = await asyncio.start_server(self._client, self.host, self.port)
        self.port = int(self._server.sockets[0].getsockname()[1])

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            up_reader, up_writer = await asyncio.open_connection(*self.upstream)
        except OSError:
            writer.close()
            return
        self._writers |= {writer, up_writer}
        a = asyncio.create_task(self._pipe(reader, up_writer, "to_device"))
        b = asyncio.create_task(self._pipe(up_reader, writer, "from_device"))
        self._tasks |= {a, b}
        try:
            await asyncio.wait({a, b}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for t in (a, b):
                t.cancel()
            for w in (writer, up_writer):
                w.close()
                self._writers.discard(w)
            self._tasks -= {a, b}

    async def _pipe(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter, direction: str) -> None:
        while True:
            try:
                data = await reader.read(4096)
            except OSError:
                return
            if not data:
                return
            if self.stalled:
                self.dropped_bytes += len(data)
                continue
            if self.tap is not None:
                data = _tapped(self.tap, direction, data)
            writer.write(data)
            with contextlib.suppress(OSError):
                await writer.drain()

    async def close(self) -> None:
        """Stop listening and drop every connection."""
        if self._server is not None:
            self._server.close()
        for t in list(self._tasks):
            t.cancel()
        for w in list(self._writers):
            w.close()
        if self._tasks:
            await asyncio.gather(*self._tasks, return_exceptions=True)
        if self._server is not None:
            with contextlib.suppress(OSError):
                await self._server.wait_closed()
            self._server = None
