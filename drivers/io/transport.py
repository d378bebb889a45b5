"""Byte transports chosen by URL: serial devices, pseudo-terminals and TCP sockets.

URLs accepted by :func:`open_transport`:

* a device path with an optional baud rate: ``/dev/ttyACM0``, ``/dev/ttyUSB0?baud=19200``,
  a pty slave path such as ``/dev/pts/7`` (or a symlink to one);
* the same with a scheme: ``serial:///dev/ttyUSB0?baud=115200``;
* ``socket://HOST:PORT`` for a raw TCP byte stream (baud settings are ignored).

Serial ports are opened non-blocking and read through ``loop.add_reader``, so a transport
never blocks the event loop and never buffers more than one ``read`` worth of bytes itself
(the kernel's tty buffer is the bound). Every ``OSError`` and every end-of-file becomes
:class:`~drivers.errors.DeviceDisconnected` with a message naming the likely cause.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import os
import termios
from dataclasses import dataclass
from typing import Protocol
from urllib.parse import parse_qs, urlsplit

import serial

from drivers.errors import DeviceDisconnected

#: Baud rate used when a serial URL does not say (USB CDC ports ignore it anyway).
DEFAULT_BAUD = 115200
#: Largest single write handed to the kernel at once.
_WRITE_CHUNK = 65536


class Transport(Protocol):
    """A bidirectional byte stream to one device.

    ``read`` waits until at least one byte is available and returns at most ``max_bytes``;
    it never returns ``b""``: end of stream raises ``DeviceDisconnected`` instead. After
    ``close`` every other call raises ``DeviceDisconnected``.
    """

    @property
    def url(self) -> str:
        """The URL this transport was opened with."""
        ...

    async def read(self, max_bytes: int = 4096) -> bytes:
        """Wait for data and return 1..max_bytes bytes."""
        ...

    async def write(self, data: bytes) -> None:
        """Send all of ``data`` (waits while the kernel buffer is full)."""
        ...

    async def set_baud(self, baud: int) -> None:
        """Change the line speed (no effect on TCP, USB CDC and ptys)."""
        ...

    async def close(self) -> None:
        """Release the port. Idempotent."""
        ...


@dataclass(frozen=True, slots=True)
class TransportUrl:
    """A parsed transport URL."""

    kind: str  # "serial" or "socket"
    path: str  # device path for serial
    host: str  # host for socket
    port: int  # TCP port for socket
    baud: int | None  # requested baud for serial, None = default


def parse_url(url: str) -> TransportUrl:
    """Parse a transport URL (see the module docstring).

    Raises:
        ValueError: the URL is malformed (the message says which part).
    """
    if url.startswith("socket://"):
        parts = urlsplit(url)
        if not parts.hostname or parts.port is None:
            raise ValueError(f"socket URL needs host and port: {url!r} (e.g. socket://127.0.0.1:10940)")
        return TransportUrl("socket", "", parts.hostname, parts.port, None)
    rest = url[len("serial://") :] if url.startswith("serial://") else url
    if "://" in rest:
        raise ValueError(f"unsupported transport URL scheme: {url!r} (use a device path or socket://)")
    path, _, query = rest.partition("?")
    if not path:
        raise ValueError(f"serial URL has no device path: {url!r}")
    baud: int | None = None
    if query:
        params = parse_qs(query, strict_parsing=True)
        unknown = set(params) - {"baud"}
        if unknown:
            raise ValueError(f"unknown serial URL parameter(s) {sorted(unknown)} in {url!r}")
        try:
            baud = int(params["baud"][-1])
        except ValueError as exc:
            raise ValueError(f"baud must be an integer in {url!r}") from exc
        if baud <= 0:
            raise ValueError(f"baud must be positive in {url!r}")
    return TransportUrl("serial", path, "", 0, baud)


def describe_os_error(exc: OSError, what: str) -> str:
    """A one-line message naming the likely cause of an OS error on ``what``."""
    causes = {
        errno.ENOENT: "no such device (unplugged, powered off or wrong port?)",
        errno.ENXIO: "no such device (unplugged or the emulator stopped?)",
        errno.ENODEV: "no such device (unplugged?)",
        errno.EIO: "I/O error (device unplugged, powered off or the other end closed)",
        errno.EACCES: "permission denied (is the user in the dialout group?)",
        errno.EPERM: "permission denied (is the user in the dialout group?)",
        errno.EBUSY: "device busy (another program has it open)",
        errno.ECONNREFUSED: "connection refused (nothing is listening there)",
        errno.ECONNRESET: "connection reset by the device",
        errno.EPIPE: "broken pipe (the device closed the connection)",
        errno.ETIMEDOUT: "connection timed out (host unreachable?)",
        errno.EHOSTUNREACH: "host unreachable",
        errno.ENETUNREACH: "network unreachable",
    }
    cause = causes.get(exc.errno or -1, exc.strerror or str(exc))
    return f"{what}: {cause} [{type(exc).__name__} errno={exc.errno}]"


class SerialTransport:
    """A serial device or pty, configured by pyserial and pumped with non-blocking fds."""

    def __init__(self, url: str, port: serial.Serial) -> None:
        self._url = url
        self._port: serial.Serial | None = port
        self._fd = port.fileno()
        os.set_blocking(self._fd, False)
        self._block_for_one_byte()

    def _block_for_one_byte(self) -> None:
        # pyserial leaves VMIN=0 for timeout=0, and then a raw tty read returns 0 bytes when
        # idle even with O_NONBLOCK; VMIN=1 makes "no data" EAGAIN, so 0 bytes means hangup.
        attrs = termios.tcgetattr(self._fd)
        attrs[6][termios.VMIN] = 1
        attrs[6][termios.VTIME] = 0
        termios.tcsetattr(self._fd, termios.TCSANOW, attrs)

    @classmethod
    def open(cls, url: str, path: str, baud: int) -> SerialTransport:
        """Open ``path`` raw 8N1 at ``baud`` and drop whatever was queued before we came."""
        try:
            port = serial.Serial(path, baudrate=baud, timeout=0, write_timeout=0)
        except OSError as exc:  # serial.SerialException is an OSError and carries errno
            if exc.errno is not None:
                raise DeviceDisconnected(describe_os_error(exc, f"cannot open {path}")) from exc
            raise DeviceDisconnected(f"cannot open {path}: {exc}") from exc
        try:
            port.reset_input_buffer()
            return cls(url, port)
        except (OSError, termios.error) as exc:
            port.close()
            raise DeviceDisconnected(f"cannot configure {path}: {exc}") from exc

    @property
    def url(self) -> str:
        return self._url

    def _require_open(self) -> serial.Serial:
        if self._port is None:
            raise DeviceDisconnected(f"{self._url}: transport is closed")
        return self._port

    async def _wait(self, add: str) -> None:
        loop = asyncio.get_running_loop()
        ready = loop.create_future()

        def wake() -> None:
            if not ready.done():
                ready.set_result(None)

        adder, remover = (
            (loop.add_reader, loop.remove_reader) if add == "r" else (loop.add_writer, loop.remove_writer)
        )
        adder(self._fd, wake)
        try:
            await ready
        finally:
            # The fd may have been closed by close() while we waited.
            if self._port is not None:
                remover(self._fd)

    async def read(self, max_bytes: int = 4096) -> bytes:
        while True:
            self._require_open()
            try:
                data = os.read(self._fd, max_bytes)
            except BlockingIOError:
                await self._wait("r")
                continue
            except OSError as exc:
                raise DeviceDisconnected(describe_os_error(exc, f"read from {self._url}")) from exc
            if not data:
                raise DeviceDisconnected(f"read from {self._url}: end of file (device closed or unplugged)")
            return data

    async def write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            self._require_open()
            try:
                sent = os.write(self._fd, view[:_WRITE_CHUNK])
            except BlockingIOError:
                await self._wait("w")
                continue
            except OSError as exc:
                raise DeviceDisconnected(describe_os_error(exc, f"write to {self._url}")) from exc
            view = view[sent:]

    async def set_baud(self, baud: int) -> None:
        port = self._require_open()
        try:
            port.baudrate = baud
            self._block_for_one_byte()
        except (OSError, ValueError, termios.error) as exc:
            raise DeviceDisconnected(f"set baud {baud} on {self._url}: {exc}") from exc

    async def close(self) -> None:
        port, self._port = self._port, None
        if port is None:
            return
        loop = asyncio.get_running_loop()
        loop.remove_reader(self._fd)
        loop.remove_writer(self._fd)
        with contextlib.suppress(OSError):  # the device is already gone; nothing to release
            port.close()


class TcpTransport:
    """A raw TCP byte stream over asyncio streams."""

    def __init__(self, url: str, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self._url = url
        self._reader = reader
        self._writer: asyncio.StreamWriter | None = writer

    @classmethod
    async def open(cls, url: str, host: str, port: int) -> TcpTransport:
        try:
            reader, writer = await asyncio.open_connection(host, port)
        except OSError as exc:
            raise DeviceDisconnected(describe_os_error(exc, f"connect to {host}:{port}")) from exc
        return cls(url, reader, writer)

    @property
    def url(self) -> str:
        return self._url

    async def read(self, max_bytes: int = 4096) -> bytes:
        if self._writer is None:
            raise DeviceDisconnected(f"{self._url}: transport is closed")
        try:
            data = await self._reader.read(max_bytes)
        except OSError as exc:
            raise DeviceDisconnected(describe_os_error(exc, f"read from {self._url}")) from exc
        if not data:
            raise DeviceDisconnected(f"read from {self._url}: connection closed by the device")
        return data

    async def write(self, data: bytes) -> None:
        if self._writer is None:
            raise DeviceDisconnected(f"{self._url}: transport is closed")
        try:
            self._writer.write(data)
            await self._writer.drain()
        except OSError as exc:
            raise DeviceDisconnected(describe_os_error(exc, f"write to {self._url}")) from exc

    async def set_baud(self, baud: int) -> None:
        if self._writer is None:
            raise DeviceDisconnected(f"{self._url}: transport is closed")

    async def close(self) -> None:
        writer, self._writer = self._writer, None
        if writer is None:
            return
        writer.close()
        with contextlib.suppress(OSError):  # the peer already reset the connection
            await writer.wait_closed()


async def open_transport(url: str, default_baud: int = DEFAULT_BAUD) -> Transport:
    """Open the transport named by ``url``.

    Args:
        url: see the module docstring.
        default_baud: baud rate for serial URLs without ``?baud=`` (e.g. 19200 for an
            RS-232 URG-04LX).

    Raises:
        ValueError: malformed URL.
        DeviceDisconnected: the device or listener is not there (the message says why).
    """
    parsed = parse_url(url)
    if parsed.kind == "socket":
        return await TcpTransport.open(url, parsed.host, parsed.port)
    return SerialTransport.open(url, parsed.path, parsed.baud or default_baud)
