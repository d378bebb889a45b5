"""Sans-I/O codec for NMEA-style compass sentences: HDG/HDT/HDM, XDR and HMR3000 ``$PTNTHPR``.

Wire messages keep the device's own units (degrees, compass heading clockwise from north,
aviation pitch/roll). :class:`~drivers.compass.nmea_stream.NmeaAttitudeTracker` converts them, once, to the
project's REP-103 convention (see :mod:`drivers.compass.types`); the stream framing is in
:mod:`drivers.compass.nmea_stream` too.

Framing: ``$<talker><type>,<fields>*<hh>\\r\\n``; the checksum is the XOR of every byte
strictly between ``$`` and ``*``. Numbers are written with a fixed number of decimals per
message (``decimals``), so that ``encode(parse(line)) == line`` for every sentence the
device sends (the HMR3000 writes one decimal, or none in its integer/mil mode).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from drivers.errors import ProtocolError

#: NMEA 0183 allows 82 characters including ``$`` and CR LF; leave room for sloppy devices.
DEFAULT_MAX_LINE_BYTES = 128

HeadingKind = Literal["HDG", "HDT", "HDM"]


def nmea_checksum(body: bytes) -> int:
    """XOR of the bytes between ``$`` and ``*``."""
    value = 0
    for byte in body:
        value ^= byte
    return value


def _frame(body: str) -> bytes:
    raw = body.encode("ascii")
    return b"$" + raw + f"*{nmea_checksum(raw):02X}\r\n".encode("ascii")


def _fmt(value: float | None, decimals: int) -> str:
    if value is None:
        return ""
    return f"{value:.{decimals}f}"


def _num(field: str, what: str) -> float | None:
    if field == "":
        return None
    try:
        value = float(field)
    except ValueError as exc:
        raise ProtocolError(f"{what}: {field!r} is not a number") from exc
    if not math.isfinite(value):
        raise ProtocolError(f"{what}: {field!r} is not finite")
    return value


def _decimals_of(field: str) -> int:
    return len(field) - field.index(".") - 1 if "." in field else 0


def _first_decimals(fields: list[str]) -> int:
    for field in fields:
        if field and field.lstrip("-+").replace(".", "", 1).isdigit():
            return _decimals_of(field)
    return 1


@dataclass(frozen=True, slots=True)
class NmeaHeading:
    """``$--HDG`` (magnetic sensor heading, deviation, variation), ``$--HDT`` or ``$--HDM``.

    Attributes:
        kind: ``HDG``, ``HDT`` (true) or ``HDM`` (magnetic).
        heading_deg: compass heading, degrees clockwise from north; None when null.
        deviation_deg: HDG only; signed, east positive (the E/W letter folded in).
        variation_deg: HDG only; signed, east positive.
        talker: two-letter talker id (``HC`` magnetic compass, ``HE`` gyro).
        decimals: digits after the decimal point when encoding.
    """

    kind: HeadingKind
    heading_deg: float | None
    deviation_deg: float | None = None
    variation_deg: float | None = None
    talker: str = "HC"
    decimals: int = 1

    def check(self) -> None:
        """Raise ``ProtocolError`` when a field is out of its range."""
        if self.heading_deg is not None and not 0.0 <= self.heading_deg <= 360.0:
            raise ProtocolError(f"{self.kind} heading {self.heading_deg} outside 0..360 degrees")
        if self.kind != "HDG" and (self.deviation_deg is not None or self.variation_deg is not None):
            raise ProtocolError(f"{self.kind} carries no deviation/variation")

    def encode(self) -> bytes:
        """The sentence with checksum and CR LF."""
        d = self.decimals
        head = _fmt(self.heading_deg, d)
        if self.kind == "HDT":
            return _frame(f"{self.talker}HDT,{head},T")
        if self.kind == "HDM":
            return _frame(f"{self.talker}HDM,{head},M")
        parts = [head]
        for value in (self.deviation_deg, self.variation_deg):
            if value is None:
                parts += ["", ""]
            else:
                parts += [_fmt(abs(value), d), "W" if value < 0 else "E"]
        return _frame(f"{self.talker}HDG," + ",".join(parts))


@dataclass(frozen=True, slots=True)
class Transducer:
    """One ``type,value,unit,name`` quadruplet of ``$--XDR``.

    ``kind`` ``A`` is an angle in degrees (unit ``D``); the HMR3000 names them ``PITCH`` and
    ``ROLL`` and also sends ``G`` (magnetic field) quadruplets ``MAGX``..``MAGZ``.
    """

    kind: str
    value: float | None
    unit: str
    name: str
    decimals: int = 1


@dataclass(frozen=True, slots=True)
class NmeaTransducers:
    """``$--XDR``: transducer measurements (HMR3000: pitch and roll in degrees)."""

    measurements: tuple[Transducer, ...]
    talker: str = "HC"

    def check(self) -> None:
        """Raise ``ProtocolError`` for an empty sentence."""
        if not self.measurements:
            raise ProtocolError("XDR without measurements")

    def angle_deg(self, name: str) -> float | None:
        """The angle transducer called ``name`` (e.g. ``PITCH``), or None."""
        for m in self.measurements:
            if m.kind == "A" and m.name == name:
                return m.value
        return None

    def encode(self) -> bytes:
        """The sentence with checksum and CR LF."""
        parts: list[str] = []
        for m in self.measurements:
            parts += [m.kind, _fmt(m.value, m.decimals), m.unit, m.name]
        return _frame(f"{self.talker}XDR," + ",".join(parts))


#: HMR3000 status letters: L low alarm, M low warning, N normal, O high warning,
#: P high alarm, C tuning analog circuit. On an alarm the device nulls the field.
HPR_STATUS = frozenset("LMNOPC")


@dataclass(frozen=True, slots=True)
class HprSentence:
    """Honeywell HMR3000 ``$PTNTHPR,heading,st,pitch,st,roll,st``.

    Attributes:
        heading_deg: degrees clockwise from north, or None (nulled on an alarm).
        pitch_deg: degrees, nose up positive (device convention), or None.
        roll_deg: degrees, right side down positive (device convention), or None.
        heading_status, pitch_status, roll_status: one of ``L M N O P C``.
        decimals: digits after the point when encoding (0 in integer/mil mode).
    """

    heading_deg: float | None
    pitch_deg: float | None
    roll_deg: float | None
    heading_status: str = "N"
    pitch_status: str = "N"
    roll_status: str = "N"
    decimals: int = 1

    def check(self) -> None:
        """Raise ``ProtocolError`` for an unknown status letter or an impossible angle."""
        for status in (self.heading_status, self.pitch_status, self.roll_status):
            if status not in HPR_STATUS:
                raise ProtocolError(f"HPR status {status!r} is not one of L M N O P C")
        if self.heading_deg is not None and not 0.0 <= self.heading_deg <= 360.0:
            raise ProtocolError(f"HPR heading {self.heading_deg} outside 0..360 degrees")
        for name, value in (("pitch", self.pitch_deg), ("roll", self.roll_deg)):
            if value is not None and not -180.0 <= value <= 180.0:
                raise ProtocolError(f"HPR {name} {value} outside -180..180 degrees")

    def encode(self) -> bytes:
        """The sentence with checksum and CR LF."""
        d = self.decimals
        return _frame(
            f"PTNTHPR,{_fmt(self.heading_deg, d)},{self.heading_status},"
            f"{_fmt(self.pitch_deg, d)},{self.pitch_status},{_fmt(self.roll_deg, d)},{self.roll_status}"
        )


@dataclass(frozen=True, slots=True)
class NmeaQuery:
    """A host -> HMR3000 query: ``$TNHCQ,HDG`` / ``HDT`` / ``XDR`` or ``$PTNT,HPR`` (and others)."""

    target: str
    proprietary: bool = False

    def encode(self) -> bytes:
        """The sentence with checksum and CR LF."""
        body = f"PTNT,{self.target}" if self.proprietary else f"TNHCQ,{self.target}"
        return _frame(body)


NmeaMessage = NmeaHeading | NmeaTransducers | HprSentence | NmeaQuery


def _signed(value_field: str, dir_field: str, what: str) -> float | None:
    value = _num(value_field, what)
    if value is None:
        return None
    if dir_field not in ("E", "W"):
        raise ProtocolError(f"{what}: direction {dir_field!r} is not E or W")
    return -value if dir_field == "W" else value


def parse_sentence(body: str) -> NmeaMessage:
    """Decode the text between ``$`` and ``*`` (checksum already verified).

    Raises:
        ProtocolError: unknown sentence or malformed field.
    """
    fields = body.split(",")
    head = fields[0]
    if head == "PTNTHPR":
        if len(fields) != 7:
            raise ProtocolError(f"PTNTHPR needs 6 fields, got {len(fields) - 1}")
        hpr = HprSentence(
            _num(fields[1], "HPR heading"),
            _num(fields[3], "HPR pitch"),
            _num(fields[5], "HPR roll"),
            fields[2],
            fields[4],
            fields[6],
            _first_decimals([fields[1], fields[3], fields[5]]),
        )
        hpr.check()
        return hpr
    if head == "PTNT" and len(fields) == 2:
        return NmeaQuery(fields[1], proprietary=True)
    if len(head) != 5:
        raise ProtocolError(f"unknown sentence {head!r}")
    talker, kind = head[:2], head[2:]
    if kind == "HCQ" and talker == "TN" and len(fields) == 2:
        return NmeaQuery(fields[1])
    simple: dict[str, HeadingKind] = {"HDT": "HDT", "HDM": "HDM"}
    if kind in simple:
        if len(fields) != 3 or fields[2] != kind[2]:
            raise ProtocolError(f"{kind} must be '{kind},x.x,{kind[2]}'")
        msg = NmeaHeading(
            simple[kind], _num(fields[1], kind), talker=talker, decimals=_first_decimals(fields[1:2])
        )
        msg.check()
        return msg
    if kind == "HDG":
        if len(fields) != 6:
            raise ProtocolError(f"HDG needs 5 fields, got {len(fields) - 1}")
        hdg = NmeaHeading(
            "HDG",
            _num(fields[1], "HDG heading"),
            _signed(fields[2], fields[3], "HDG deviation"),
            _signed(fields[4], fields[5], "HDG variation"),
            talker,
            _first_decimals([fields[1], fields[2], fields[4]]),
        )
        hdg.check()
        return hdg
    if kind == "XDR":
        rest = fields[1:]
        if not rest or len(rest) % 4:
            raise ProtocolError(f"XDR needs quadruplets, got {len(rest)} fields")
        quads = tuple(
            Transducer(
                rest[i],
                _num(rest[i + 1], f"XDR {rest[i + 3]}"),
                rest[i + 2],
                rest[i + 3],
                _decimals_of(rest[i + 1]) if rest[i + 1] else 1,
            )
            for i in range(0, len(rest), 4)
        )
        xdr = NmeaTransducers(quads, talker)
        xdr.check()
        return xdr
    raise ProtocolError(f"unknown sentence {head!r}")
