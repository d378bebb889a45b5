"""Hosting a sans-I/O device emulator on a pseudo-terminal or a TCP listener.

An emulator is a pure object (:class:`EmulatorProtocol`): bytes from the client go into
``receive`` and its answer comes back; ``poll(now_ns)`` returns bytes the device sends on
its own (continuous scans, a streaming compass). A host owns the I/O:

* :class:`PtyHost` opens ``os.openpty()``, puts the slave in raw mode and keeps the slave
  fd open itself, so the master never sees EIO between clients. Clients open ``.path``.
* :class:`TcpHost` listens on ``127.0.0.1`` (port 0 = any free port); ``.url`` is
  ``socket://127.0.0.1:PORT``. Several clients may connect: a reply goes to the client
  whose bytes caused it, spontaneous ``poll`` output goes to every client.

Fault hooks for the simulator and fault tests:

* ``drop()`` closes the pty pair (or every connection and the listener): the driver sees
  the device vanish, exactly as on unplug or power loss.
* ``restore()`` brings the device back. A pty gets a *new* slave path from the kernel;
  pass ``link=`` to :class:`PtyHost` to get a stable symlink that ``restore()`` re-points
  atomically, and give the driver the link path. A TCP host listens on the same port again.
  If the emulator has a ``reset()`` method it is called first (a power cycle).

Outgoing bytes that the client does not read are queued up to ``max_pending_bytes`` and
then dropped (and counted in ``dropped_bytes``), as a real device's data is lost when the
host stops reading; the emulator itself never blocks.
"""

from __future__ import annotations

import abc
import asyncio
import contextlib
import os
import sys
import time
import tty
from collections.abc import Callable
from pathlib import Path
from types import TracebackType
from typing import Protocol, runtime_checkable

#: Longest wait between two ``poll`` calls when the emulator gives no deadline.
DEFAULT_TICK_S = 0.005
#: Default cap on bytes queued for a client that does not read.
DEFAULT_MAX_PENDING = 1 << 20


class EmulatorProtocol(Protocol):
    """A sans-I/O device emulator."""

    def receive(self, data: bytes) -> bytes:
        """Feed bytes the client sent; return the bytes the device answers (maybe b"")."""
        ...

    def poll(self, now_ns: int) -> bytes:
        """Return bytes the device sends on its own at ``now_ns`` (b"" when nothing is due)."""
        ...


@runtime_checkable
class HasDeadline(Protocol):
    """Optional: emulators that know when ``poll`` next has something to send."""

    def next_deadline_ns(self) -> int | None:
        """Clock time of the next spontaneous output, or None when idle."""
        ...


@runtime_checkable
class Resettable(Protocol):
    """Optional: emulators that model a power cycle on ``restore()``."""

    def reset(self) -> None:
        """Return to the power-up state."""
        ...


class _HostBase(abc.ABC):
    """The poll loop shared by both hosts."""

    def __init__(self, emulator: EmulatorProtocol, clock: Callable[[], int], tick_s: float) -> None:
        self.emulator = emulator
        self._clock = clock
        self._tick_s = tick_s
        self._waiter: asyncio.Future[None] | None = None
        self._task: asyncio.Task[None] | None = None
        self.dropped_bytes = 0

    def _timeout_s(self) -> float:
        if isinstance(self.emulator, HasDeadline):
            deadline = self.emulator.next_deadline_ns()
            if deadline is not None:
                return max(0.0, min(self._tick_s, (deadline - self._clock()) / 1e9))
        return self._tick_s

    @abc.abstractmethod
    def _broadcast(self, data: bytes) -> None:
        """Send spontaneous output to whoever is connected."""

    def _wake(self) -> None:
        waiter = self._waiter
        if waiter is not None and not waiter.done():
            waiter.set_result(None)

    async def run(self) -> None:
        """Serve until cancelled: call ``poll`` on time and send its output."""
        loop = asyncio.get_running_loop()
        while True:
            # A bare future + call_later rather than wait_for(Event.wait()): cheaper per tick,
            # and cancelling it never waits on an inner task.
            self._waiter = loop.create_future()
            timer = loop.call_later(self._timeout_s(), self._wake)
            try:
                await self._waiter
            finally:
                timer.cancel()
                self._waiter = None
            out = self.emulator.poll(self._clock())
            if out:
                self._broadcast(out)

    def _reset_emulator(self) -> None:
        if isinstance(self.emulator, Resettable):
            self.emulator.reset()


class PtyHost(_HostBase):
    """Serve an emulator on a pseudo-terminal; clients open :attr:`path`.

    Args:
        emulator: the device.
        clock: ns clock passed to ``poll``.
        link: optional symlink path kept pointing at the current slave (stable across
            ``drop``/``restore``).
        max_pending_bytes: bound of the outgoing queue.
    """

    def __init__(
        self,
        emulator: EmulatorProtocol,
        clock: Callable[[], int] = time.monotonic_ns,
        link: str | os.PathLike[str] | None = None,
        max_pending_bytes: int = DEFAULT_MAX_PENDING,
        tick_s: float = DEFAULT_TICK_S,
    ) -> None:
        super().__init__(emulator, clock, tick_s)
        self._link = Path(link) if link is not None else None
        self._max_pending = max_pending_bytes
        self._master: int | None = None
        self._slave: int | None = None
        self._slave_path = ""
        self._pending = bytearray()
        self._open_pty()

    @property
    def path(self) -> str:
        """The path a client opens: the symlink if one was asked for, else the slave."""
        return str(self._link) if self._link is not None else self._slave_path

    @property
    def slave_path(self) -> str:
        """The current kernel slave path (changes on ``restore``)."""
        return self._slave_path

    @property
    def connected(self) -> bool:
        """False between ``drop()`` and ``restore()``."""
        return self._master is not None

    def _open_pty(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        self._slave_path = os.ttyname(slave)
        if self._link is not None:
            tmp = self._link.with_name(self._link.name + ".tmp")
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
            tmp.symlink_to(self._slave_path)
            os.replace(tmp, self._link)  # atomic: a client never sees the link missing
        with contextlib.suppress(RuntimeError):
            asyncio.get_running_loop().add_reader(master, self._on_readable)

    def _close_pty(self) -> None:
        master, slave = self._master, self._slave
        self._master = self._slave = None
        self._pending.clear()
        if master is not None:
            with contextlib.suppress(RuntimeError):
                loop = asyncio.get_running_loop()
                loop.remove_reader(master)
                loop.remove_writer(master)
            os.close(master)
        if slave is not None:
            os.close(slave)

    def _ensure_reader(self) -> None:
        if self._master is not None:
            asyncio.get_running_loop().add_reader(self._master, self._on_readable)

    def _on_readable(self) -> None:
        if self._master is None:
            return
        try:
            data = os.read(self._master, 65536)
        except BlockingIOError:
            return
        except OSError:
            return  # EIO cannot happen while we hold the slave; ignore spurious wake-ups
        if data:
            reply = self.emulator.receive(data)
            if reply:
                self._broadcast(reply)
            self._wake()

    def _broadcast(self, data: bytes) -> None:
        if self._master is None:
            return
        room = self._max_pending - len(self._pending)
        if len(data) > room:
            self.dropped_bytes += len(data) - max(room, 0)
            data = data[: max(room, 0)]
        self._pending += data
        self._flush()

    def _flush(self) -> None:
        if self._master is None:
            return
        loop = asyncio.get_running_loop()
        while self._pending:
            try:
                sent = os.write(self._master, self._pending[:65536])
            except BlockingIOError:
                loop.add_writer(self._master, self._flush)
                return
            except OSError:
                self._pending.clear()
                return
            del self._pending[:sent]
        loop.remove_writer(self._master)

    def drop(self) -> None:
        """Close the pty pair: the client's next read fails as on unplug."""
        self._close_pty()

    def restore(self) -> None:
        """Open a new pty (new slave path; the ``link`` is re-pointed) and power-cycle."""
        if self._master is not None:
            return
        self._reset_emulator()
        self._open_pty()

    async def run(self) -> None:
        self._ensure_reader()
        await super().run()

    async def __aenter__(self) -> PtyHost:
        self._task = asyncio.create_task(self.run())
        return self

    async def __aexit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        await self.close()

    async def close(self) -> None:
        """Stop serving, close the pty and remove the link."""
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None
        self._close_pty()
        if self._link is not None:
            with contextlib.suppress(FileNotFoundError):
                self._link.unlink()


class TcpHost(_HostBase):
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

    async def __aexit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        await self.close()

    async def close(self) -> None:
        """Stop serving and close every connection."""
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None
        server = self._server
        self.drop()
        if server is not None:
            await server.wait_closed()
        if self._handlers:
            await asyncio.gather(*self._handlers, return_exceptions=True)


def parse_listen(listen: str) -> tuple[str, int]:
    """Parse ``tcp://HOST:PORT`` (or ``socket://``, or bare ``HOST:PORT``) for ``--listen``.

    Raises:
        ValueError: malformed address.
    """
    rest = listen
    for scheme in ("tcp://", "socket://"):
        if rest.startswith(scheme):
            rest = rest[len(scheme) :]
    host, sep, port_text = rest.rpartition(":")
    if not sep or not host or not port_text.isdigit() or not 0 <= int(port_text) <= 65535:
        raise ValueError(f"--listen wants tcp://HOST:PORT, got {listen!r}")
    return host, int(port_text)


async def serve(
    emulator: EmulatorProtocol,
    pty: bool,
    listen: str | None,
    clock: Callable[[], int] = time.monotonic_ns,
    ready: Callable[[str], None] | None = None,
) -> None:
    """Run ``emulator`` on a pty (``pty=True``) or on ``listen`` until cancelled.

    Prints ``listening on <path or url>`` to stdout (flushed) once clients can connect, and
    calls ``ready(where)`` if given. With neither ``pty`` nor ``listen``, a pty is used.

    Raises:
        ValueError: ``listen`` is malformed.
        OSError: the port cannot be bound.
    """
    host: PtyHost | TcpHost
    if listen is not None and not pty:
        address, port = parse_listen(listen)
        host = TcpHost(emulator, clock=clock, host=address, port=port)
        await host.start()
        where = host.url
    else:
        host = PtyHost(emulator, clock=clock)
        where = host.path
    print(f"listening on {where}", flush=True)
    if ready is not None:
        ready(where)
    try:
        await host.run()
    finally:
        await host.close()
        sys.stdout.flush()
