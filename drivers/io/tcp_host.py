"""An emulator served on a TCP listener (see :mod:`drivers.io.emulator_host`)."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable

from drivers.io.host_core import DEFAULT_MAX_PENDING, DEFAULT_TICK_S, EmulatorProtocol, HostBase


class TcpHost(HostBase):
    """Serve an emulator on a TCP listener; clients connect to :attr:`url`.

    Call ``await start()`` (or use ``async with``) before reading ``url``.
    """

    def __init__(
        self,
        emulator: EmulatorProtocol,
        clock: Callable[[], int] = time.monotonic_ns,
        host: str = "127.0.0.1",
        port: int = 0,
        max_pending_bytes: int = DEFAULT_MAX_PENDING,
        tick_s: float = DEFAULT_TICK_S,
    ) -> None:
        super().__init__(emulator, clock, tick_s)
        self.host = host
        self.port = port
        self._max_pending = max_pending_bytes
        self._server: asyncio.Server | None = None
        self._clients: set[asyncio.StreamWriter] = set()
        self._handlers: set[asyncio.Task[None]] = set()
        self._restarting: asyncio.Task[None] | None = None

    @property
    def url(self) -> str:
        """``socket://HOST:PORT`` (the real port once started)."""
        return f"socket://{self.host}:{self.port}"

    @property
    def connected(self) -> bool:
        """False between ``drop()`` and ``restore()``."""
        return self._server is not None

    @property
    def serving(self) -> bool:
        """True once the listener accepts connections (``restore()`` re-binds in a task)."""
        return self._server is not None and self._server.is_serving()

    @property
    def client_count(self) -> int:
        """Number of connected clients."""
        return len(self._clients)

    async def start(self) -> None:
        """Start listening (binds the port; idempotent)."""
        if self._server is not None:
            return
        self._server = await asyncio.start_server(self._serve_client, self.host, self.port)
        self.port = int(self._server.sockets[0].getsockname()[1])

    async def _serve_client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        if task is not None:
            self._handlers.add(task)
        self._clients.add(writer)
        try:
            while True:
                data = await reader.read(65536)
                if not data:
                    break
                reply = self.emulator.receive(data)
                if reply:
                    self._send(writer, reply)
                self._wake()
        except OSError:
            pass  # client reset the connection: same as a clean close for a device
        finally:
            self._clients.discard(writer)
            writer.close()
            if task is not None:
                self._handlers.discard(task)

    def _send(self, writer: asyncio.StreamWriter, data: bytes) -> None:
        transport = writer.transport
        room = self._max_pending - transport.get_write_buffer_size()
        if len(data) > room:
            self.dropped_bytes += len(data) - max(room, 0)
            data = data[: max(room, 0)]
        if data and not transport.is_closing():
            writer.write(data)

    def _broadcast(self, data: bytes) -> None:
        for writer in list(self._clients):
            self._send(writer, data)

    def _disconnect_all(self) -> None:
        for writer in list(self._clients):
            writer.transport.abort()
        self._clients.clear()
        for task in list(self._handlers):
            task.cancel()

    def drop(self) -> None:
        """Close every connection and stop listening (a device that lost power)."""
        self._disconnect_all()
        if self._server is not None:
            self._server.close()
            self._server = None

    def restore(self) -> None:
        """Listen again on the same port (power-cycling the emulator)."""
        if self._server is not None:
            return
        self._reset_emulator()
        # Keep a reference: the loop holds tasks only weakly.
        self._restarting = asyncio.get_running_loop().create_task(self.start())

    async def __aenter__(self) -> TcpHost:
        await self.start()
        self._task = asyncio.create_task(self.run())
        return self

    async def close(self) -> None:
        """Stop serving and close every connection."""
        await self._stop_run_task()
        server = self._server
        self.drop()
        if server is not None:
            await server.wait_closed()
        if self._handlers:
            await asyncio.gather(*self._handlers, return_exceptions=True)
