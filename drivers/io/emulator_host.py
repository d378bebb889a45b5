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

import asyncio
import contextlib
import os
import sys
import time
import tty
from collections.abc import Callable
from pathlib import Path

from drivers.io.host_core import (
    DEFAULT_MAX_PENDING,
    DEFAULT_TICK_S,
    EmulatorProtocol,
    HasDeadline,
    HostBase,
    Resettable,
)
from drivers.io.tcp_host import TcpHost

__all__ = [
    "DEFAULT_MAX_PENDING",
    "DEFAULT_TICK_S",
    "EmulatorProtocol",
    "HasDeadline",
    "PtyHost",
    "Resettable",
    "TcpHost",
    "parse_listen",
    "serve",
]


class PtyHost(HostBase):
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

    async def close(self) -> None:
        """Stop serving, close the pty and remove the link."""
        await self._stop_run_task()
        self._close_pty()
        if self._link is not None:
            with contextlib.suppress(FileNotFoundError):
                self._link.unlink()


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
