"""The URG-04LX driver: keeps the laser alive over any transport and delivers scans.

Start-up as real clients do: a bare LF (flush), ``QT``; status ``E`` means SCIP 1.1 ->
``SCIP2.0``; status ``0E`` means time-adjust mode -> ``TM2``; then an optional ``SS`` to the
wanted bit rate, ``VV``, ``PP``, ``II``, ``BM``, and polled ``GD``/``GS`` or continuous
``MD``/``MS``. On stop it sends ``QT`` and ``RS``. Any fault (unplug, timeout, garbage
that hides every reply) ends the session; it reconnects with exponential backoff and
reports every change through ``listener.on_state``.

The device timer (24-bit ms, wraps every ~4.66 h) is unwrapped and mapped to the driver's
clock with the minimum observed (receive - device) offset over the last scans, minus the
time the mirror takes from step 0 to the window's last step, so ``host_stamp_ns`` is the
host time of step 0.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections import deque
from collections.abc import Callable
from types import TracebackType

from drivers.errors import DeviceMismatch, DeviceStatusError, DeviceTimeout, DriverError
from drivers.io.transport import Transport, open_transport, parse_url
from drivers.laser.codec import ScipParser
from drivers.laser.delivery import LaserListener, NullListener, ScanStamper, reply_command
from drivers.laser.messages import (
    AMAX,
    AMIN,
    Command,
    LaserScanMsg,
    ScanCommand,
    ScanReply,
    ScipReply,
    SensorParams,
    SensorStatus,
    StatusReply,
    VersionInfo,
)
from drivers.laser.scip_kernel import warm_up
from drivers.laser.timing import TimestampMapper
from drivers.state import DeviceState, LinkState

_log = logging.getLogger(__name__)


class _Silent(DeviceTimeout):
    """No SCIP reply at start-up: possibly a wrong line speed."""


class LaserDriver:
    """Drive one URG-04LX.

    Args:
        url: transport URL (``/dev/ttyACM0``, ``/dev/ttyUSB0?baud=19200``, ``socket://…``).
        listener: receives scans and state.
        mode: ``GD``/``GS`` (polled at ``poll_hz``) or ``MD``/``MS`` (continuous).
        first_step, last_step, cluster: the scan window (cluster 0 and 1 both mean 1).
        clock: ns clock for stamps and rates.
        baud: line speed to open a serial port at (URG-04LX RS-232 default 19200;
            ignored by USB, ptys and TCP). When the sensor does not answer, the next attempt
            tries the next rate of 19200, 115200, 57600, 250000, 500000, 750000, as
            urg_library does (unless the URL fixes ``?baud=``).
        target_baud: if set, switch the sensor to this rate with ``SS`` after connecting.
        reply_timeout_s: how long to wait for any answer or scan.
        backoff_s, max_backoff_s: reconnect delays (doubling up to the max).
    """

    def __init__(
        self,
        url: str,
        listener: LaserListener | None = None,
        mode: str = "GD",
        first_step: int = AMIN,
        last_step: int = AMAX,
        cluster: int = 1,
        clock: Callable[[], int] = time.monotonic_ns,
        baud: int = 19200,
        target_baud: int | None = None,
        poll_hz: float = 10.0,
        reply_timeout_s: float = 1.0,
        backoff_s: float = 0.05,
        max_backoff_s: float = 5.0,
        max_reply_bytes: int = 8192,
    ) -> None:
        self.scan_command = ScanCommand(mode, first_step, last_step, cluster)
        self.scan_command.check()
        self.url = url
        self.listener: LaserListener = listener if listener is not None else NullListener()
        self._clock = clock
        self.baud = baud
        self.target_baud = target_baud
        bauds = [baud, *([target_baud] if target_baud else []), 19200, 115200, 57600, 250000, 500000, 750000]
        self._bauds = list(dict.fromkeys(bauds))
        self._baud_index = 0
        self._fixed_baud = parse_url(url).baud is not None if url else True
        self.bytes_received = 0
        self.poll_period_s = 1.0 / poll_hz
        self.reply_timeout_s = reply_timeout_s
        self.backoff_s = backoff_s
        self.max_backoff_s = max_backoff_s
        self.parser = ScipParser(max_reply_bytes=max_reply_bytes)
        warm_up()
        self._stamper = ScanStamper(self.scan_command)
        self.version: VersionInfo | None = None
        self.params: SensorParams | None = None
        self.status: SensorStatus | None = None
        self.scans = 0
        self.stale_scans = 0  # scans not of our window or before start-up finished
        self.listener_errors = 0  # exceptions raised by the listener (logged, not fatal)
        self.reconnects = 0
        self._link = LinkState.STOPPED
        self._last_error: str | None = None
        self._sessions = 0
        self._stamps: deque[int] = deque(maxlen=64)
        self._transport: Transport | None = None
        self._waiting: tuple[str, asyncio.Future[ScipReply]] | None = None
        self._scan_event = asyncio.Event()
        self._task: asyncio.Task[None] | None = None
        self._stopping = False
        self._stream_error: DeviceStatusError | None = None

    # ------------------------------------------------------------------ public API

    @property
    def gaps(self) -> int:
        """Continuous scans missing according to the device timer."""
        return self._stamper.gaps

    @property
    def timestamps(self) -> TimestampMapper:
        """The device-timer to host-time mapping in use."""
        return self._stamper.timestamps

    @property
    def state(self) -> DeviceState:
        """A snapshot of the driver's health."""
        now = self._clock()
        recent = [t for t in self._stamps if now - t <= 2_000_000_000]
        rate = 0.0
        if len(recent) >= 2 and recent[-1] > recent[0]:
            rate = (len(recent) - 1) * 1e9 / (recent[-1] - recent[0])
        return DeviceState(
            name="laser",
            link=self._link,
            last_error=self._last_error,
            message_rate_hz=rate,
            checksum_errors=self.parser.checksum_errors,
            resyncs=self.parser.resyncs,
            reconnects=self.reconnects,
            stamp_ns=now,
        )

    async def start(self) -> None:
        """Run the driver in a background task (returns at once)."""
        if self._task is None:
            self._stopping = False
            self._task = asyncio.create_task(self.run(), name="laser-driver")

    async def stop(self) -> None:
        """Stop: QT + RS to the sensor (best effort), close the port, report STOPPED."""
        self._stopping = True
        task, self._task = self._task, None
        if task is not None:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task

    async def __aenter__(self) -> LaserDriver:
        await self.start()
        return self

    async def __aexit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        await self.stop()

    async def run(self) -> None:
        """Connect, stream, and reconnect with backoff until cancelled."""
        delay = self.backoff_s
        ticker = asyncio.create_task(self._report_periodically())
        try:
            while True:
                self._set_link(LinkState.CONNECTING)
                scans_before = self.scans
                try:
                    baud = self._bauds[self._baud_index % len(self._bauds)]
                    transport = await open_transport(self.url, default_baud=baud)
                except DriverError as exc:
                    self._fault(exc)
                else:
                    try:
                        await self._session(transport)
                    except _Silent as exc:
                        if not self._fixed_baud:
                            self._baud_index += 1  # maybe the line speed is wrong: try the next
                        self._fault(exc)
                    except (DriverError, ValueError) as exc:
                        self._fault(exc)
                    finally:
                        await self._shutdown(transport)
                if self.scans > scans_before:
                    delay = self.backoff_s  # the link worked: start backing off afresh
                await asyncio.sleep(delay)
                delay = min(delay * 2, self.max_backoff_s)
        finally:
            ticker.cancel()
            self._set_link(LinkState.STOPPED)

    # ------------------------------------------------------------------ session

    async def _session(self, transport: Transport) -> None:
        self._transport = transport
        self.parser.reset()
        self._stamper.reset()
        reader = asyncio.create_task(self._read_loop(transport))
        try:
            await self._handshake(transport)
            if self._sessions:
                self.reconnects += 1
            self._sessions += 1
            self._last_error = None
            self._set_link(LinkState.CONNECTED)
            if self.scan_command.continuous:
                await self._stream(reader)
            else:
                await self._poll(reader)
        finally:
            reader.cancel()
            with contextlib.suppress(asyncio.CancelledError, DriverError):
                await reader
            self._transport = None

    async def _handshake(self, transport: Transport) -> None:
        await transport.write(b"\n")  # a bare LF flushes a half-sent command; no reply
        received = self.bytes_received
        try:
            reply = await self._request(Command("QT"))
        except DeviceTimeout as exc:
            got = self.bytes_received - received
            if got:
                raise _Silent(
                    f"{self.url}: {got} bytes but no SCIP 2.0 reply to QT: not a URG laser, "
                    "or the wrong bit rate"
                ) from exc
            raise _Silent(f"{self.url}: no reply to QT (laser off, unplugged, or wrong bit rate?)") from exc
        if isinstance(reply, StatusReply) and reply.status == "E":
            reply = await self._request(Command("SCIP2.0"))
            if not (isinstance(reply, StatusReply) and reply.ok):
                raise DeviceMismatch(f"{self.url}: SCIP2.0 switch refused ({reply})")
            reply = await self._request(Command("QT"))
        elif isinstance(reply, StatusReply) and reply.status == "0E":
            await self._request(Command("TM", "2"))  # stuck in time-adjust mode
            reply = await self._request(Command("QT"))
        self._require_ok(reply)
        if self.target_baud is not None:
            ss = await self._request(Command("SS", f"{self.target_baud:06d}"))
            if isinstance(ss, StatusReply) and ss.status == "00":
                await transport.set_baud(self.target_baud)
            elif not (isinstance(ss, StatusReply) and ss.status == "03"):
                self._require_ok(ss)
        version = await self._request(Command("VV"))
        params = await self._request(Command("PP"))
        status = await self._request(Command("II"))
        if not isinstance(version, VersionInfo) or not isinstance(params, SensorParams):
            self._require_ok(version if not isinstance(version, VersionInfo) else params)
            raise DeviceMismatch(f"{self.url}: VV/PP replies are not a URG's")
        self.version, self.params = version, params
        self.status = status if isinstance(status, SensorStatus) else None
        bm = await self._request(Command("BM"))
        if not (isinstance(bm, StatusReply) and bm.status in ("00", "02")):
            self._require_ok(bm)

    def _require_ok(self, reply: ScipReply) -> None:
        if isinstance(reply, StatusReply) and not reply.ok:
            raise reply.error()

    async def _poll(self, reader: asyncio.Task[None]) -> None:
        loop = asyncio.get_running_loop()
        next_at = loop.time()
        misses = 0
        while True:
            try:
                reply = await self._request(self.scan_command)
            except DeviceTimeout:
                # A reply lost to line noise: retry, but a silent sensor is a fault.
                misses += 1
                if misses >= 3:
                    raise
                continue
            misses = 0
            if isinstance(reply, StatusReply):
                if reply.status == "10":  # laser went off (e.g. a sensor reset): switch on
                    await self._request(Command("BM"))
                else:
                    raise reply.error()
            next_at = max(next_at + self.poll_period_s, loop.time())
            await asyncio.sleep(next_at - loop.time())

    async def _stream(self, reader: asyncio.Task[None]) -> None:
        self._stream_error = None
        ack = await self._request(self.scan_command)
        self._require_ok(ack)
        self._stream_error = None  # the ack itself is matched as the reply, not an error
        while True:
            self._scan_event.clear()
            try:
                async with asyncio.timeout(self.reply_timeout_s):
                    await self._scan_event.wait()
            except TimeoutError as exc:
                what = f"no {self.scan_command.name} scan for {self.reply_timeout_s} s"
                raise DeviceTimeout(f"{self.url}: {what}") from exc
            if reader.done():
                reader.result()  # re-raises the transport's DeviceDisconnected
            if self._stream_error is not None:
                raise self._stream_error

    async def _request(self, cmd: Command | ScanCommand) -> ScipReply:
        transport = self._transport
        assert transport is not None
        name = "SCIP2.0" if cmd.name == "SCIP2.0" else cmd.name[:2]
        fut: asyncio.Future[ScipReply] = asyncio.get_running_loop().create_future()
        self._waiting = (name, fut)
        try:
            await transport.write(cmd.encode())
            # asyncio.timeout, not wait_for: on 3.11 wait_for can swallow a cancel that
            # races with the reply, and then stop() would never finish.
            async with asyncio.timeout(self.reply_timeout_s):
                return await fut
        except TimeoutError as exc:
            raise DeviceTimeout(
                f"{self.url}: no answer to {cmd.encode()!r} within {self.reply_timeout_s} s"
            ) from exc
        finally:
            self._waiting = None

    async def _read_loop(self, transport: Transport) -> None:
        try:
            while True:
                data = await transport.read(65536)
                self.bytes_received += len(data)
                for reply in self.parser.feed(data):
                    self._dispatch(reply)
        except DriverError as exc:
            # Wake whoever waits so the session ends now, not at its timeout.
            if self._waiting is not None and not self._waiting[1].done():
                self._waiting[1].set_exception(exc)
            self._scan_event.set()
            raise

    def _dispatch(self, reply: ScipReply) -> None:
        if isinstance(reply, ScanReply):
            if self._wanted(reply):
                self._deliver(reply)
            else:
                # e.g. MD data another client left running, arriving before our QT stops it
                self.stale_scans += 1
        name = reply_command(reply)
        if (
            isinstance(reply, StatusReply)
            and not reply.ok
            and self.scan_command.continuous
            and name == self.scan_command.name
            and self._stream_error is None
        ):
            # e.g. 21-49 "processing stopped to verify an error", 50-97 hardware trouble
            self._stream_error = reply.error()
            self._scan_event.set()
        waiting = self._waiting
        # An MD/MS data reply is not the answer to the MD command itself (the ack is).
        is_stream_data = isinstance(reply, ScanReply) and reply.command[0] == "M"
        if waiting is not None and waiting[0] == name and not waiting[1].done() and not is_stream_data:
            waiting[1].set_result(reply)

    def _wanted(self, scan: ScanReply) -> bool:
        return self._link == LinkState.CONNECTED and self._stamper.wanted(scan)

    def _deliver(self, scan: ScanReply) -> None:
        now = self._clock()
        msg = self._stamper.stamp(scan, now)
        self.scans += 1
        self._stamps.append(now)
        self._scan_event.set()
        try:
            self.listener.on_scan(msg)
        except Exception:
            # A faulty consumer must not take the laser link down with it.
            self.listener_errors += 1
            _log.exception("laser listener on_scan failed")

    async def _shutdown(self, transport: Transport) -> None:
        if self._stopping or self._link == LinkState.CONNECTED:
            with contextlib.suppress(DriverError, OSError):
                # Best effort: stop the laser and reset, so the next client finds it idle.
                async with asyncio.timeout(0.2):
                    await transport.write(b"QT\nRS\n")
        with contextlib.suppress(DriverError, OSError):
            await transport.close()

    # ------------------------------------------------------------------ state

    def _fault(self, exc: BaseException) -> None:
        self._last_error = str(exc) or type(exc).__name__
        self._set_link(LinkState.FAULTED, force=True)

    def _set_link(self, link: LinkState, force: bool = False) -> None:
        if link != self._link or force:
            self._link = link
            self._notify_state()

    def _notify_state(self) -> None:
        try:
            self.listener.on_state(self.state)
        except Exception:
            self.listener_errors += 1
            _log.exception("laser listener on_state failed")

    async def _report_periodically(self) -> None:
        while True:
            await asyncio.sleep(1.0)
            self._notify_state()


__all__ = ["LaserDriver", "LaserListener", "LaserScanMsg", "TimestampMapper"]
