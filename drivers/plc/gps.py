"""GPS fixes from PLC4: NMEA GGA/RMC text (via pynmea2) or latitude/longitude registers.

PLC4 either forwards the receiver's sentences as text (the driver feeds them to
:class:`NmeaGpsReader`) or packs the position into registers (:func:`fix_from_registers`;
scaling documented in docs/plc-registers.md). Latitude and longitude stay in degrees, the
universal unit for geodetic coordinates; everything else is SI.
"""

from __future__ import annotations

import datetime as dt
import math
from dataclasses import dataclass
from typing import Any, Literal

import pynmea2

#: NMEA sentences are at most 82 characters; accept some slack, drop anything longer.
DEFAULT_MAX_LINE_CHARS = 128
KNOTS_TO_MPS = 1852.0 / 3600.0
#: Register scaling: latitude/longitude in 1e-7 degree, altitude in decimetres.
DEG_SCALE = 1e-7
ALT_SCALE_M = 0.1

GpsSource = Literal["nmea", "registers"]


@dataclass(frozen=True, slots=True)
class GpsFix:
    """One position fix.

    Attributes:
        stamp_ns: host time when the fix was decoded.
        latitude_deg, longitude_deg: WGS-84, north/east positive.
        valid: the receiver reports a usable fix (GGA quality 1..5, RMC status A).
        fix_quality: GGA quality (0 none, 1 GPS, 2 DGPS, ...); RMC gives 1 or 0.
        satellites: satellites used, when known.
        altitude_m: above mean sea level, when known (GGA, registers).
        speed_mps: speed over ground, when known (RMC).
        course_rad: course over ground, clockwise from true north (a compass-style
            bearing, not a yaw), when known (RMC).
        utc_time: the receiver's UTC time of the fix, when known.
        source: ``nmea`` or ``registers``.
    """

    stamp_ns: int
    latitude_deg: float
    longitude_deg: float
    valid: bool
    fix_quality: int
    satellites: int | None = None
    altitude_m: float | None = None
    speed_mps: float | None = None
    course_rad: float | None = None
    utc_time: dt.time | None = None
    source: GpsSource = "nmea"


def _int_or_none(value: Any) -> int | None:
    try:
        return int(value)
    except (TypeError, ValueError):
        return None


def _float_or_none(value: Any) -> float | None:
    try:
        f = float(value)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def fix_from_sentence(sentence: pynmea2.NMEASentence, stamp_ns: int) -> GpsFix | None:
    """GGA or RMC -> fix; other sentence types give None."""
    if isinstance(sentence, pynmea2.GGA):
        quality = _int_or_none(sentence.gps_qual) or 0
        return GpsFix(
            stamp_ns,
            float(sentence.latitude),
            float(sentence.longitude),
            1 <= quality <= 5,
            quality,
            satellites=_int_or_none(sentence.num_sats),
            altitude_m=_float_or_none(sentence.altitude),
            utc_time=sentence.timestamp,
        )
    if isinstance(sentence, pynmea2.RMC):
        valid = sentence.status == "A"
        speed = _float_or_none(sentence.spd_over_grnd)
        course = _float_or_none(sentence.true_course)
        return GpsFix(
            stamp_ns,
            float(sentence.latitude),
            float(sentence.longitude),
            valid,
            1 if valid else 0,
            speed_mps=None if speed is None else speed * KNOTS_TO_MPS,
            course_rad=None if course is None else math.radians(course),
            utc_time=sentence.timestamp,
        )
    return None


class NmeaGpsReader:
    """Line-splitting GGA/RMC reader with counters; never raises for stream content.

    Args:
        max_line_chars: longer lines are dropped and counted in ``bad_lines``.
    """

    def __init__(self, max_line_chars: int = DEFAULT_MAX_LINE_CHARS) -> None:
        self.max_line_chars = max_line_chars
        self._partial = ""
        self._discarding = False
        self.checksum_errors = 0
        self.bad_lines = 0
        self.last_error: str | None = None

    def feed(self, text: str | bytes, stamp_ns: int) -> list[GpsFix]:
        """Consume text (any chunking); return the fixes of complete GGA/RMC lines."""
        if isinstance(text, bytes):
            text = text.decode("ascii", errors="replace")
        if self._discarding:  # inside an overlong line: skip to its end
            if "\n" not in text:
                return []
            text = text[text.index("\n") + 1 :]
            self._discarding = False
        lines = (self._partial + text).split("\n")
        self._partial = lines.pop()
        if len(self._partial) > self.max_line_chars:
            self._reject(f"GPS line longer than {self.max_line_chars} characters")
            self._partial = ""
            self._discarding = True
        fixes = []
        for line in lines:
            fix = self.parse_line(line, stamp_ns)
            if fix is not None:
                fixes.append(fix)
        return fixes

    def parse_line(self, line: str, stamp_ns: int) -> GpsFix | None:
        """Parse one complete line; None (and a counter) for anything that is not a good fix."""
        line = line.strip()
        if not line:
            return None
        if len(line) > self.max_line_chars:
            self._reject(f"GPS line longer than {self.max_line_chars} characters")
            return None
        if "$" in line:
            line = line[line.rindex("$") :]  # resync: garbage before the last '$'
        try:
            sentence = pynmea2.parse(line, check=True)
            return fix_from_sentence(sentence, stamp_ns)
        except pynmea2.ChecksumError as exc:
            self.checksum_errors += 1
            self.last_error = f"GPS checksum error: {exc}"
        except (pynmea2.ParseError, pynmea2.SentenceTypeError, ValueError, TypeError) as exc:
            self._reject(f"bad GPS sentence {line[:20]!r}: {exc}")
        return None

    def _reject(self, why: str) -> None:
        self.bad_lines += 1
        self.last_error = why


def fix_from_registers(
    lat_e7: int, lon_e7: int, quality: int, satellites: int, altitude_dm: int, stamp_ns: int
) -> GpsFix:
    """PLC4 position registers -> fix (latitude/longitude signed 1e-7 degree, altitude dm).

    Raises:
        ValueError: latitude or longitude outside the globe (a corrupt register).
    """
    lat, lon = lat_e7 * DEG_SCALE, lon_e7 * DEG_SCALE
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise ValueError(f"GPS registers give latitude {lat} / longitude {lon}: outside the globe")
    return GpsFix(
        stamp_ns,
        lat,
        lon,
        1 <= quality <= 5,
        quality,
        satellites=satellites,
        altitude_m=altitude_dm * ALT_SCALE_M,
        source="registers",
    )


def registers_from_fix(fix: GpsFix) -> tuple[int, int, int, int, int]:
    """Inverse of :func:`fix_from_registers`: ``(lat_e7, lon_e7, quality, satellites, alt_dm)``."""
    return (
        round(fix.latitude_deg / DEG_SCALE),
        round(fix.longitude_deg / DEG_SCALE),
        fix.fix_quality,
        fix.satellites or 0,
        round((fix.altitude_m or 0.0) / ALT_SCALE_M),
    )
