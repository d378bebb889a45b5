"""Compass/AHRS driver: keeps the device open, decodes frames, reports attitude and health.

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

from drivers.compass.codec import NmeaAttitudeTracker, NmeaCompassParser, NmeaQuery
from drivers.compass.types import COMPASS_FORMATS, CompassAttitude, CompassFormat, CompassMsg
from drivers.compass.xsens import Mid, XsensFrame, XsensParser, attitude_from_euler
from drivers.compass.xsens_data import LegacyOutputConfig, MtData, MtData2
from drivers.errors import DeviceDisconnected, ProtocolError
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


class CompassDecoder:
    """Bytes -> attitudes for one format (sans-I/O; the driver and the probe share it)."""

    def __init__(self, fmt: CompassFormat, legacy_config: LegacyOutputConfig | None = None) -> None:
        if fmt not in COMPASS_FORMATS:
            raise ValueError(f"unknown compass format {fmt!r}; choose one of {', '.join(COMPASS_FORMATS)}")
        self.fmt = fmt
        self.legacy_config = legacy_config or LegacyOutputConfig()
        self.legacy_config.check()
        self.nmea = NmeaCompassParser()
        self.tracker = NmeaAttitudeTracker()
        self.xsens = XsensParser()
        self.bad_payloads = 0
        self.last_error: str | None = None
        #: Xsens frames that are not measurements (acks, DeviceID, ...), for the probe.
        self.other_frames: list[XsensFrame] = []

    @property
    def checksum_errors(self) -> int:
        """Bad checksums so far."""
        return self.nmea.checksum_errors + self.xsens.checksum_errors

    @property
    def resyncs(self) -> int:
        """Garbage bytes, rejected lines/frames and undecodable payloads so far."""
        return (
            self.nmea.garbage_bytes
            + self.nmea.bad_lines
            + self.xsens.garbage_bytes
            + self.xsens.too_long
            + self.bad_payloads
        )

    def feed(self, data: bytes) -> list[CompassAttitude]:
        """Consume bytes; return the attitudes they complete. Never raises for stream content."""
        out: list[CompassAttitude] = []
        if self.fmt in ("nmea", "hmr3000"):
            for msg in self.nmea.feed(data):
                att = self.tracker.update(msg)
                if att is not None:
                    out.append(att)
            self.last_error = self.nmea.last_error or self.last_error
            return out
        for frame in self.xsens.feed(data):
            try:
                att = self._xsens_attitude(frame)
            except ProtocolError as exc:
                self.bad_payloads += 1
                self.last_error = str(exc)
                continue
            if att is not None:
                out.append(att)
        self.last_error = self.xsens.last_error or self.last_error
        return out

    def _learn_output_config(self, frame: XsensFrame) -> None:
        """Adopt the OutputMode/OutputSettings a legacy MTi reports (answers to requests)."""
        cfg = self.legacy_config
        if frame.mid == Mid.OUTPUT_MODE_ACK and len(frame.data) == 2:
            new = LegacyOutputConfig(int.from_bytes(frame.data, "big"), cfg.settings)
        elif frame.mid == Mid.OUTPUT_SETTINGS_ACK and len(frame.data) == 4:
            new = LegacyOutputConfig(cfg.mode, int.from_bytes(frame.data, "big"))
        else:
            return
        new.check()  # ProtocolError: the device is set up in a way we cannot decode
        self.legacy_config = new

    def _xsens_attitude(self, frame: XsensFrame) -> CompassAttitude | None:
        if self.fmt == "xsens-mtdata":
            self._learn_output_config(frame)
        if frame.mid == Mid.MT_DATA and self.fmt == "xsens-mtdata":
            return attitude_from_euler(
                MtData.decode(frame.data, self.legacy_config).euler(self.legacy_config)
            )
        if frame.mid == Mid.MT_DATA2 and self.fmt == "xsens-mtdata2":
            euler = MtData2.decode(frame.data).euler()
            if euler is None:
                raise ProtocolError("MTData2 without EulerAngles or Quaternion: configure orientation output")
            return attitude_from_euler(euler)
        if len(self.other_frames) < 16:
            self.other_frames.append(frame)
        return None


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
