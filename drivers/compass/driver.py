"""Compass/AHRS driver: keeps the device open, decodes frames, reports attitude and health.

This module owns the I/O (open, wake, read, reconnect); the bytes -> attitude decoding is
the sans-I/O :class:`drivers.compass.decoder.CompassDecoder`.

Usage::

    driver = CompassDriver("/dev/ttyUSB1", "hmr3000", listener)
    await driver.start()      # runs in the background, reconnecting with backoff
    ...
    await driver.close()

Every decoded frame becomes one :class:`CompassMsg` via ``listener.on_compass`` (angles in
our convention, see :mod:`drivers.compass.types`). ``listener.on_state`` gets a
``DeviceState`` on every change and about once per second.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Callable

from drivers.compass.codec import NmeaQuery
from drivers.compass.decoder import CompassDecoder
from drivers.compass.types import CompassFormat, CompassMsg
from drivers.compass.xsens import Mid, XsensFrame
from drivers.compass.xsens_data import LegacyOutputConfig
from drivers.errors import DeviceDisconnected
from drivers.io.transport import Transport, open_transport
from drivers.link_health import BackgroundDriver, LinkHealth
from drivers.state import DeviceState, LinkState

#: Baud rates when the URL gives none (ignored on ptys and sockets).
DEFAULT_BAUD: dict[str, int] = {
    "nmea": 4800,
    "hmr3000": 19200,
    "xsens-mtdata": 115200,
    "xsens-mtdata2": 115200,
}


class CompassListener:
    """Receives compass output; override what you need (every method is a no-op)."""

    def on_compass(self, msg: CompassMsg) -> None:
        """One attitude reading."""

    def on_state(self, state: DeviceState) -> None:
        """Link health changed (and about once per second)."""


class CompassDriver(BackgroundDriver):
    """Reads one compass; reconnects after unplug or power loss with exponential backoff.

    Args:
        url: device path (``?baud=N`` optional), pty path or ``socket://host:port``.
        fmt: ``nmea``, ``hmr3000``, ``xsens-mtdata`` or ``xsens-mtdata2``.
        listener: receives ``on_compass`` and ``on_state``.
        clock: ns clock for host stamps and health.
        legacy_config: OutputMode/Settings of a legacy MTi (``xsens-mtdata``); None asks
            the device at every connect (ReqOutputMode/ReqOutputSettings) and starts
            from Euler + sample counter until it answers.
        stale_after_s: no attitude for this long marks the link faulted (it recovers by
            itself when frames come back).
        backoff_min_s, backoff_max_s: reconnect delay range (doubling).
    """

    task_name = "compass"

    def __init__(
        self,
        url: str,
        fmt: CompassFormat,
        listener: CompassListener,
        clock: Callable[[], int] = time.monotonic_ns,
        *,
        legacy_config: LegacyOutputConfig | None = None,
        stale_after_s: float = 1.0,
        backoff_min_s: float = 0.05,
        backoff_max_s: float = 2.0,
    ) -> None:
        self.url = url
        self.fmt = fmt
        self.listener = listener
        self.clock = clock
        self.legacy_config = legacy_config
        self.decoder = CompassDecoder(fmt, legacy_config)
        self.health = LinkHealth("compass", listener, clock)
        self.stale_after_s = stale_after_s
        self.backoff_min_s = backoff_min_s
        self.backoff_max_s = backoff_max_s
        self.messages = 0
        self._task: asyncio.Task[None] | None = None
        self._transport: Transport | None = None
        self._delay_s = backoff_min_s

    @property
    def state(self) -> DeviceState:
        """Current health snapshot."""
        return self.health.snapshot()

    async def _release(self) -> None:
        await self._close_transport()

    async def run(self) -> None:
        """Connect, read, reconnect; returns only when cancelled."""
        self._delay_s = self.backoff_min_s
        while True:
            try:
                self._transport = await open_transport(self.url, DEFAULT_BAUD[self.fmt])
            except (DeviceDisconnected, ValueError, OSError) as exc:
                self.health.set_link(LinkState.FAULTED, f"cannot open {self.url}: {exc}")
                await self._backoff()
                continue
            try:
                await self._wake(self._transport)
                await self._read_loop(self._transport)
            except DeviceDisconnected as exc:
                self.health.set_link(LinkState.FAULTED, f"compass lost: {exc}")
            finally:
                await self._close_transport()
            await self._backoff()

    async def _backoff(self) -> None:
        await asyncio.sleep(self._delay_s)
        self._delay_s = min(self.backoff_max_s, self._delay_s * 2)

    async def _read_loop(self, transport: Transport) -> None:
        self.health.set_link(LinkState.CONNECTING)
        stale_ns = round(self.stale_after_s * 1e9)
        last_ok = self.clock()
        while True:
            try:
                data = await asyncio.wait_for(transport.read(4096), self.stale_after_s)
            except TimeoutError:
                data = b""
            now = self.clock()
            attitudes = self.decoder.feed(data) if data else []
            self.health.set_counters(self.decoder.checksum_errors, self.decoder.resyncs)
            for att in attitudes:
                self.messages += 1
                self.health.message(now)
                self.listener.on_compass(CompassMsg(now, att.yaw_rad, att.pitch_rad, att.roll_rad))
            if attitudes:
                last_ok = now
                self._delay_s = self.backoff_min_s  # a working link restarts the backoff
                self.health.set_link(LinkState.CONNECTED)
            elif now - last_ok >= stale_ns:
                what = f"bytes but no valid {self.fmt} frames" if data else f"no {self.fmt} frames"
                detail = f" (last error: {self.decoder.last_error})" if self.decoder.last_error else ""
                self.health.set_link(
                    LinkState.FAULTED, f"{what} from {self.url} for {self.stale_after_s:g} s{detail}"
                )
                await self._wake(transport)
                last_ok = now  # wake again one stale period later
            self.health.tick()

    async def _wake(self, transport: Transport) -> None:
        """Nudge a device that is not streaming (left in config mode, or set to polled output).

        Xsens: GoToMeasurement; HMR3000: one ``$PTNT,HPR`` query. Both are harmless to a
        device that is already streaming. Plain NMEA compasses have no query.
        """
        if self.fmt == "xsens-mtdata" and self.legacy_config is None:
            # The legacy MTData layout depends on the device's settings: ask for them.
            for mid in (Mid.GO_TO_CONFIG, Mid.OUTPUT_MODE, Mid.OUTPUT_SETTINGS):
                await transport.write(XsensFrame(mid).encode())
        if self.fmt.startswith("xsens"):
            await transport.write(XsensFrame(Mid.GO_TO_MEASUREMENT).encode())
        elif self.fmt == "hmr3000":
            await transport.write(NmeaQuery("HPR", proprietary=True).encode())

    async def _close_transport(self) -> None:
        transport, self._transport = self._transport, None
        if transport is not None:
            with contextlib.suppress(DeviceDisconnected, OSError):
                await transport.close()
