"""NMEA compass byte stream -> checked sentences -> attitudes (sans-I/O).

:class:`NmeaCompassParser` frames and checks sentences (:mod:`drivers.compass.codec` parses
each one); :class:`NmeaAttitudeTracker` joins heading and tilt sentences into
:class:`~drivers.compass.types.CompassAttitude` values in the REP-103 convention.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from drivers.compass.codec import (
    DEFAULT_MAX_LINE_BYTES,
    HprSentence,
    NmeaHeading,
    NmeaMessage,
    NmeaTransducers,
    nmea_checksum,
    parse_sentence,
)
from drivers.compass.types import CompassAttitude, heading_deg_to_yaw_rad
from drivers.errors import FrameTooLong, ProtocolError


class NmeaCompassParser:
    """Splits a byte stream into checked sentences.

    ``feed`` never raises for stream content: a bad checksum is counted in
    ``checksum_errors``, undecodable or too-long lines in ``bad_lines`` and bytes outside
    any line in ``garbage_bytes``; a ``$`` inside a line restarts the line there (resync).

    Args:
        max_line_bytes: a line longer than this is dropped (counted in ``bad_lines``).
        require_checksum: reject sentences without ``*hh`` (the HMR3000 always sends one).
    """

    def __init__(self, max_line_bytes: int = DEFAULT_MAX_LINE_BYTES, require_checksum: bool = True) -> None:
        self.max_line_bytes = max_line_bytes
        self.require_checksum = require_checksum
        self._line = bytearray()
        self._in_line = False
        self._overflow = False
        self.checksum_errors = 0
        self.bad_lines = 0
        self.garbage_bytes = 0
        self.last_error: str | None = None

    def feed(self, data: bytes) -> list[NmeaMessage]:
        """Consume bytes; return every complete, valid sentence in order."""
        out: list[NmeaMessage] = []
        for byte in data:
            if byte == 0x24:  # '$' always starts a fresh line, dropping a partial one
                if self._in_line and (self._line or self._overflow):
                    self._reject(f"sentence cut short by '$' after {len(self._line)} bytes")
                self._line.clear()
                self._in_line = True
                self._overflow = False
            elif not self._in_line:
                if byte not in (0x0D, 0x0A):
                    self.garbage_bytes += 1
            elif byte == 0x0A:
                self._in_line = False
                if self._overflow:
                    self._reject(str(FrameTooLong(f"NMEA line longer than {self.max_line_bytes} bytes")))
                else:
                    msg = self._decode(bytes(self._line).rstrip(b"\r"))
                    if msg is not None:
                        out.append(msg)
                self._line.clear()
            elif len(self._line) >= self.max_line_bytes:
                self._overflow = True
            else:
                self._line.append(byte)
        return out

    def _reject(self, why: str) -> None:
        self.bad_lines += 1
        self.last_error = why

    def _decode(self, line: bytes) -> NmeaMessage | None:
        star = line.rfind(b"*")
        if star < 0:
            if self.require_checksum:
                self._reject("sentence without checksum")
                return None
            body = line
        else:
            body, given = line[:star], line[star + 1 :]
            try:
                expected = int(given, 16) if len(given) == 2 else -1
            except ValueError:
                expected = -1
            if expected != nmea_checksum(body):
                self.checksum_errors += 1
                self.last_error = f"NMEA checksum mismatch: {given!r} != {nmea_checksum(body):02X}"
                return None
        try:
            return parse_sentence(body.decode("ascii"))
        except (UnicodeDecodeError, ProtocolError) as exc:
            self._reject(f"bad sentence: {exc}")
            return None


@dataclass
class NmeaAttitudeTracker:
    """Combines heading sentences with the latest pitch/roll into attitudes.

    NMEA compasses send heading and tilt in separate sentences (HDG/HDT/HDM and XDR); an
    attitude is produced for each heading sentence, carrying the most recent pitch and
    roll (0 until an XDR arrives). ``$PTNTHPR`` carries all three at once. Fields nulled by
    a device alarm yield no attitude.
    """

    pitch_deg: float = 0.0
    roll_deg: float = 0.0

    def update(self, msg: NmeaMessage) -> CompassAttitude | None:
        """Feed one sentence; return the attitude it completes, if any."""
        if isinstance(msg, NmeaTransducers):
            pitch, roll = msg.angle_deg("PITCH"), msg.angle_deg("ROLL")
            if pitch is not None:
                self.pitch_deg = pitch
            if roll is not None:
                self.roll_deg = roll
            return None
        if isinstance(msg, NmeaHeading):
            if msg.heading_deg is None:
                return None
            return attitude_from_degrees(msg.heading_deg, self.pitch_deg, self.roll_deg)
        if isinstance(msg, HprSentence):
            if msg.heading_deg is None or msg.pitch_deg is None or msg.roll_deg is None:
                return None
            return attitude_from_degrees(msg.heading_deg, msg.pitch_deg, msg.roll_deg)
        return None


def attitude_from_degrees(heading_deg: float, pitch_deg: float, roll_deg: float) -> CompassAttitude:
    """Device degrees (heading CW from north, pitch nose-up +, roll right-down +) -> REP-103.

    REP-103 body axes are x forward, y left, z up, so a nose-up pitch is a negative rotation
    about y and yaw is counter-clockwise; roll about x keeps its sign (right side down).
    """
    return CompassAttitude(
        heading_deg_to_yaw_rad(heading_deg), -math.radians(pitch_deg), math.radians(roll_deg)
    )
