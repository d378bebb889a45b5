"""Byte-level compass/AHRS emulator (sans-I/O; host it with ``drivers.io.emulator_host``).

It streams at the device rate (12 frames/s by default, the paper's compass) in one of the
formats of :mod:`drivers.compass.types`, from an :class:`AttitudeSource`:

* ``nmea``: ``$HCXDR`` (pitch, roll) followed by ``$HCHDG`` each period.
* ``hmr3000``: ``$PTNTHPR`` each period; answers the queries ``$PTNT,HPR``,
  ``$TNHCQ,HDG``/``HDT``/``XDR`` with one sentence each.
* ``xsens-mtdata`` / ``xsens-mtdata2``: MTData (legacy, layout from
  :class:`LegacyOutputConfig`) or MTData2 (PacketCounter + EulerAngles); answers
  GoToConfig (stops streaming), GoToMeasurement (resumes), ReqDID, ReqFWRev,
  Req/SetOutputMode and Req/SetOutputSettings (legacy), and sends Error 0x04 for
  anything else.
"""

from __future__ import annotations

import math
import struct
import time
from collections.abc import Callable

from drivers.compass.codec import (
    HprSentence,
    NmeaHeading,
    NmeaQuery,
    NmeaTransducers,
    Transducer,
)
from drivers.compass.nmea_stream import NmeaCompassParser
from drivers.compass.types import COMPASS_FORMATS, AttitudeSource, CompassFormat, yaw_rad_to_heading_deg
from drivers.compass.xsens import (
    ERROR_INVALID_MESSAGE,
    Mid,
    Reference,
    XsensFrame,
    XsensParser,
    encode_reals,
    euler_from_attitude,
)
from drivers.compass.xsens_data import (
    MODE_TEMPERATURE,
    SETTINGS_SAMPLE_COUNTER,
    LegacyOutputConfig,
    MtData,
    mtdata2_euler,
)
from drivers.errors import ProtocolError

#: Identity the emulated Xsens reports (an MTi-series id) and its firmware 2.8.1.
XSENS_DEVICE_ID = 0x00500123
XSENS_FIRMWARE = (2, 8, 1)


class FixedAttitude:
    """An :class:`AttitudeSource` that always reports the same attitude."""

    def __init__(self, yaw_rad: float = 0.0, pitch_rad: float = 0.0, roll_rad: float = 0.0) -> None:
        self.value = (yaw_rad, pitch_rad, roll_rad)

    def attitude(self, now_ns: int) -> tuple[float, float, float]:
        """The fixed attitude."""
        return self.value


class TurningAttitude:
    """A slowly turning robot on a gentle slope: yaw advances at ``yaw_rate_rad_s``."""

    def __init__(self, yaw_rate_rad_s: float = 0.2, pitch_rad: float = 0.05, roll_rad: float = -0.02) -> None:
        self.yaw_rate_rad_s = yaw_rate_rad_s
        self.pitch_rad = pitch_rad
        self.roll_rad = roll_rad

    def attitude(self, now_ns: int) -> tuple[float, float, float]:
        """Yaw from the clock, fixed tilt."""
        yaw = (self.yaw_rate_rad_s * now_ns * 1e-9 + math.pi) % (2 * math.pi) - math.pi
        return yaw, self.pitch_rad, self.roll_rad


class CompassEmulator:
    """Implements ``drivers.io.emulator_host.EmulatorProtocol`` (plus deadline and reset).

    Args:
        source: the attitude to report.
        fmt: output format (``COMPASS_FORMATS``).
        rate_hz: frames per second while streaming.
        clock: ns clock; ``poll`` is driven by the host with this clock's time.
        legacy_config: output mode/settings of an emulated legacy MTi.
        reference: reference frame of MTData2 Euler angles (``ENU`` is the modern default).
        decimals: digits after the point in NMEA sentences.
    """

    def __init__(
        self,
        source: AttitudeSource,
        fmt: CompassFormat,
        rate_hz: float = 12.0,
        clock: Callable[[], int] = time.monotonic_ns,
        legacy_config: LegacyOutputConfig | None = None,
        reference: Reference = "ENU",
        decimals: int = 1,
    ) -> None:
        if fmt not in COMPASS_FORMATS:
            raise ValueError(f"unknown compass format {fmt!r}; choose one of {', '.join(COMPASS_FORMATS)}")
        if not (math.isfinite(rate_hz) and 0 < rate_hz <= 1000):
            raise ValueError(f"rate_hz must be in (0, 1000], got {rate_hz}")
        self.source = source
        self.fmt = fmt
        self.period_ns = round(1e9 / rate_hz)
        self.clock = clock
        self.legacy_config = legacy_config or LegacyOutputConfig()
        self.legacy_config.check()
        self.reference: Reference = reference
        self.decimals = decimals
        self.frames_sent = 0
        self.reset()

    def reset(self) -> None:
        """Power-up state: streaming, counters cleared."""
        self.streaming = True
        self.counter = 0
        self._next_ns: int | None = None
        self._nmea = NmeaCompassParser()
        self._xsens = XsensParser()

    # --- EmulatorProtocol -------------------------------------------------------------

    def next_deadline_ns(self) -> int | None:
        """When the next frame is due (None while not streaming)."""
        if not self.streaming:
            return None
        return self._next_ns if self._next_ns is not None else self.clock()

    def poll(self, now_ns: int) -> bytes:
        """One frame when due; a host that fell far behind skips frames rather than bursting."""
        if not self.streaming:
            return b""
        if self._next_ns is None:
            self._next_ns = now_ns
        if now_ns < self._next_ns:
            return b""
        self._next_ns += self.period_ns
        if self._next_ns <= now_ns:
            self._next_ns = now_ns + self.period_ns
        return self.frame(now_ns)

    def receive(self, data: bytes) -> bytes:
        """Answer host commands."""
        if self.fmt in ("nmea", "hmr3000"):
            out = b""
            for msg in self._nmea.feed(data):
                if isinstance(msg, NmeaQuery):
                    out += self._answer_query(msg)
            return out
        return b"".join(self._answer_xsens(f) for f in self._xsens.feed(data))

    # --- frames -------------------------------------------------------------------------

    def frame(self, now_ns: int) -> bytes:
        """The streaming output for ``now_ns``."""
        yaw, pitch, roll = self.source.attitude(now_ns)
        self.frames_sent += 1
        self.counter = (self.counter + 1) & 0xFFFF
        if self.fmt == "nmea":
            return self._xdr(pitch, roll) + self._heading("HDG", yaw)
        if self.fmt == "hmr3000":
            return self._hpr(yaw, pitch, roll)
        if self.fmt == "xsens-mtdata":
            cfg = self.legacy_config
            e = euler_from_attitude(yaw, pitch, roll, cfg.reference)
            before, _, after = cfg.layout()
            # Fields other than orientation: 25 degC when temperature is on, zeros otherwise.
            prefix = bytearray(before)
            if cfg.mode & MODE_TEMPERATURE:
                prefix[:4] = encode_reals((25.0,), cfg.number_format)
            counter_bytes = 2 if cfg.settings & 0x3 == SETTINGS_SAMPLE_COUNTER else 0
            suffix = bytes(after - counter_bytes)
            msg = MtData((e.roll_deg, e.pitch_deg, e.yaw_deg), self.counter, bytes(prefix), suffix)
            return msg.encode(cfg).encode()
        e = euler_from_attitude(yaw, pitch, roll, self.reference)
        return mtdata2_euler(e, self.counter).encode().encode()

    def _device_degrees(self, yaw: float, pitch: float, roll: float) -> tuple[float, float, float]:
        # Device convention: heading clockwise in [0, 360), aviation pitch (nose up +).
        heading = round(yaw_rad_to_heading_deg(yaw), self.decimals) % 360.0
        return heading, -math.degrees(pitch), math.degrees(roll)

    def _heading(self, kind: str, yaw: float) -> bytes:
        heading, _, _ = self._device_degrees(yaw, 0.0, 0.0)
        if kind == "HDG":
            return NmeaHeading("HDG", heading, 0.0, 0.0, decimals=self.decimals).encode()
        return NmeaHeading("HDT", heading, decimals=self.decimals).encode()

    def _xdr(self, pitch: float, roll: float) -> bytes:
        _, p, r = self._device_degrees(0.0, pitch, roll)
        d = self.decimals
        return NmeaTransducers(
            (Transducer("A", round(p, d), "D", "PITCH", d), Transducer("A", round(r, d), "D", "ROLL", d))
        ).encode()

    def _hpr(self, yaw: float, pitch: float, roll: float) -> bytes:
        h, p, r = self._device_degrees(yaw, pitch, roll)
        return HprSentence(h, p, r, decimals=self.decimals).encode()

    def _answer_query(self, q: NmeaQuery) -> bytes:
        now = self.clock()
        yaw, pitch, roll = self.source.attitude(now)
        if q.proprietary and q.target == "HPR":
            return self._hpr(yaw, pitch, roll)
        if not q.proprietary and q.target in ("HDG", "HDT"):
            return self._heading(q.target, yaw)
        if not q.proprietary and q.target == "XDR":
            return self._xdr(pitch, roll)
        return b""  # the HMR3000 ignores queries it does not support

    def _answer_xsens(self, f: XsensFrame) -> bytes:
        mid = f.mid
        if mid == Mid.GO_TO_CONFIG:
            self.streaming = False
            return XsensFrame(Mid.GO_TO_CONFIG_ACK).encode()
        if mid == Mid.GO_TO_MEASUREMENT:
            self.streaming = True
            self._next_ns = None
            return XsensFrame(Mid.GO_TO_MEASUREMENT_ACK).encode()
        if mid == Mid.REQ_DID:
            return XsensFrame(Mid.DEVICE_ID, struct.pack(">I", XSENS_DEVICE_ID)).encode()
        if mid == Mid.REQ_FW_REV:
            return XsensFrame(Mid.FIRMWARE_REV, bytes(XSENS_FIRMWARE)).encode()
        if mid == Mid.WAKE_UP:
            return XsensFrame(Mid.WAKE_UP_ACK).encode()
        if mid == Mid.REQ_DATA:
            return self.frame(self.clock())
        if self.fmt == "xsens-mtdata" and mid in (Mid.OUTPUT_MODE, Mid.OUTPUT_SETTINGS):
            return self._answer_output_config(f)
        return XsensFrame(Mid.ERROR, bytes([ERROR_INVALID_MESSAGE])).encode()

    def _answer_output_config(self, f: XsensFrame) -> bytes:
        cfg = self.legacy_config
        if f.mid == Mid.OUTPUT_MODE:
            if not f.data:
                return XsensFrame(Mid.OUTPUT_MODE_ACK, struct.pack(">H", cfg.mode)).encode()
            if len(f.data) == 2 and not self.streaming:
                new = LegacyOutputConfig(struct.unpack(">H", f.data)[0], cfg.settings)
                return self._apply(new, Mid.OUTPUT_MODE_ACK)
        else:
            if not f.data:
                return XsensFrame(Mid.OUTPUT_SETTINGS_ACK, struct.pack(">I", cfg.settings)).encode()
            if len(f.data) == 4 and not self.streaming:
                new = LegacyOutputConfig(cfg.mode, struct.unpack(">I", f.data)[0])
                return self._apply(new, Mid.OUTPUT_SETTINGS_ACK)
        return XsensFrame(Mid.ERROR, bytes([ERROR_INVALID_MESSAGE])).encode()

    def _apply(self, new: LegacyOutputConfig, ack: Mid) -> bytes:
        try:
            new.check()
        except ProtocolError:
            return XsensFrame(Mid.ERROR, bytes([ERROR_INVALID_MESSAGE])).encode()
        self.legacy_config = new
        return XsensFrame(ack).encode()
