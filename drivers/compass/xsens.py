"""Sans-I/O codec for the Xsens MT binary protocol (legacy MTData 0x32 and MTData2 0x36).

Frame: ``FA FF MID LEN DATA CHECKSUM``; ``LEN = 0xFF`` announces a two-byte big-endian
extended length. The checksum makes the byte sum of everything after the preamble
(BID, MID, length bytes, data, checksum) zero modulo 256. All numbers are big-endian.

Euler angles leave this module in the device's reference frame (``EulerDeg``);
:func:`attitude_from_euler` converts them, once, to ours (:mod:`drivers.compass.types`).
"""

from __future__ import annotations

import enum
import math
import struct
from dataclasses import dataclass
from typing import Literal

from drivers.compass.types import CompassAttitude, wrap_rad
from drivers.errors import ProtocolError

PREAMBLE = 0xFA
BUS_ID = 0xFF
DEFAULT_MAX_DATA_BYTES = 2048

Reference = Literal["ENU", "NED", "NWU"]


class Mid(enum.IntEnum):
    """Message identifiers used here (a reply or acknowledgement has MID + 1)."""

    REQ_DID = 0x00
    DEVICE_ID = 0x01
    INIT_MT = 0x02
    INIT_MT_RESULTS = 0x03
    GO_TO_MEASUREMENT = 0x10
    GO_TO_MEASUREMENT_ACK = 0x11
    REQ_FW_REV = 0x12
    FIRMWARE_REV = 0x13
    GO_TO_CONFIG = 0x30
    GO_TO_CONFIG_ACK = 0x31
    MT_DATA = 0x32
    REQ_DATA = 0x34
    MT_DATA2 = 0x36
    WAKE_UP = 0x3E
    WAKE_UP_ACK = 0x3F
    RESET = 0x40
    ERROR = 0x42
    OUTPUT_MODE = 0xD0
    OUTPUT_MODE_ACK = 0xD1
    OUTPUT_SETTINGS = 0xD2
    OUTPUT_SETTINGS_ACK = 0xD3


#: Xsens error code sent in an Error (0x42) frame for a message the device does not know.
ERROR_INVALID_MESSAGE = 0x04


@dataclass(frozen=True, slots=True)
class XsensFrame:
    """One Xsens message: identifier and raw payload."""

    mid: int
    data: bytes = b""

    def encode(self) -> bytes:
        """Bytes on the wire, with the extended length form above 254 data bytes."""
        n = len(self.data)
        if n > 0xFFFF:
            raise ProtocolError(f"Xsens payload of {n} bytes exceeds 65535")
        length = bytes([n]) if n < 0xFF else bytes([0xFF, n >> 8, n & 0xFF])
        body = bytes([BUS_ID, self.mid & 0xFF]) + length + self.data
        return bytes([PREAMBLE]) + body + bytes([(-sum(body)) & 0xFF])


class XsensParser:
    """Splits a byte stream into checked frames; never raises for stream content.

    Counters: ``checksum_errors`` (bad sums), ``too_long`` (announced length above
    ``max_data_bytes``), ``garbage_bytes`` (skipped while resynchronising). After a bad
    frame the parser restarts the search one byte after the rejected preamble, so a real
    frame hidden inside garbage is still found.
    """

    def __init__(self, max_data_bytes: int = DEFAULT_MAX_DATA_BYTES) -> None:
        self.max_data_bytes = max_data_bytes
        self._buf = bytearray()
        self.checksum_errors = 0
        self.too_long = 0
        self.garbage_bytes = 0
        self.last_error: str | None = None

    def feed(self, data: bytes) -> list[XsensFrame]:
        """Consume bytes; return every complete, valid frame in order."""
        buf = self._buf
        buf += data
        out: list[XsensFrame] = []
        while buf:
            start = buf.find(b"\xfa\xff")
            if start < 0:
                keep = 1 if buf[-1] == PREAMBLE else 0
                self.garbage_bytes += len(buf) - keep
                del buf[: len(buf) - keep]
                break
            if start:
                self.garbage_bytes += start
                del buf[:start]
            if len(buf) < 4:
                break
            length, header = buf[3], 4
            if length == 0xFF:
                if len(buf) < 6:
                    break
                length, header = (buf[4] << 8) | buf[5], 6
            if length > self.max_data_bytes:
                self.too_long += 1
                self.last_error = f"Xsens frame announces {length} data bytes (limit {self.max_data_bytes})"
                self._skip_one()
                continue
            total = header + length + 1
            if len(buf) < total:
                break
            if sum(buf[1:total]) & 0xFF:
                self.checksum_errors += 1
                self.last_error = f"Xsens checksum error in MID 0x{buf[2]:02X} frame"
                self._skip_one()
                continue
            out.append(XsensFrame(buf[2], bytes(buf[header : header + length])))
            del buf[:total]
        return out

    def _skip_one(self) -> None:
        self.garbage_bytes += 1
        del self._buf[:1]


@dataclass(frozen=True, slots=True)
class EulerDeg:
    """Euler angles in degrees in the device's reference frame (roll, pitch, yaw ZYX)."""

    roll_deg: float
    pitch_deg: float
    yaw_deg: float
    reference: Reference


def attitude_from_euler(euler: EulerDeg) -> CompassAttitude:
    """Device Euler angles -> our attitude (yaw CCW from north, REP-103 pitch/roll).

    ENU yaw counts from east, so north is ENU yaw 90 deg; NED is a z-down frame, so its yaw
    and pitch change sign; NWU already matches ours.
    """
    if not all(math.isfinite(a) for a in (euler.roll_deg, euler.pitch_deg, euler.yaw_deg)):
        raise ProtocolError(f"non-finite orientation {euler}")
    roll, pitch, yaw = (math.radians(a) for a in (euler.roll_deg, euler.pitch_deg, euler.yaw_deg))
    if euler.reference == "ENU":
        return CompassAttitude(wrap_rad(yaw - math.pi / 2.0), pitch, roll)
    if euler.reference == "NED":
        return CompassAttitude(wrap_rad(-yaw), -pitch, roll)
    return CompassAttitude(wrap_rad(yaw), pitch, roll)


def euler_from_attitude(yaw_rad: float, pitch_rad: float, roll_rad: float, reference: Reference) -> EulerDeg:
    """Inverse of :func:`attitude_from_euler` (for the emulator); yaw in (-180, 180]."""
    if reference == "ENU":
        yaw, pitch = yaw_rad + math.pi / 2.0, pitch_rad
    elif reference == "NED":
        yaw, pitch = -yaw_rad, -pitch_rad
    else:
        yaw, pitch = yaw_rad, pitch_rad
    return EulerDeg(math.degrees(roll_rad), math.degrees(pitch), math.degrees(wrap_rad(yaw)), reference)


def quaternion_to_euler_deg(q0: float, q1: float, q2: float, q3: float) -> tuple[float, float, float]:
    """Unit quaternion (w, x, y, z) -> (roll, pitch, yaw) degrees, ZYX order, as Xsens defines."""
    norm = math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
    if norm == 0.0 or not math.isfinite(norm):
        raise ProtocolError("orientation quaternion has zero or non-finite norm")
    q0, q1, q2, q3 = q0 / norm, q1 / norm, q2 / norm, q3 / norm
    roll = math.atan2(2.0 * (q2 * q3 + q0 * q1), q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3)
    pitch = -math.asin(max(-1.0, min(1.0, 2.0 * (q1 * q3 - q0 * q2))))
    yaw = math.atan2(2.0 * (q1 * q2 + q0 * q3), q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3)
    return math.degrees(roll), math.degrees(pitch), math.degrees(yaw)


# --- number formats shared by both generations ------------------------------------------

_FP1220_SCALE = float(1 << 20)
_FP1632_SCALE = float(1 << 32)


def decode_reals(data: bytes, number_format: int, count: int) -> tuple[float, ...]:
    """``count`` big-endian reals: 0 float32, 1 fixed 12.20, 2 fixed 16.32, 3 float64."""
    size = real_size(number_format)
    if len(data) != size * count:
        raise ProtocolError(
            f"{count} values of format {number_format} need {size * count} bytes, got {len(data)}"
        )
    if number_format == 0:
        return struct.unpack(f">{count}f", data)
    if number_format == 1:
        return tuple(v / _FP1220_SCALE for v in struct.unpack(f">{count}i", data))
    if number_format == 3:
        return struct.unpack(f">{count}d", data)
    # fixed 16.32: 32-bit fraction followed by the signed 16-bit integer part
    out = []
    for i in range(count):
        frac, whole = struct.unpack(">Ih", data[6 * i : 6 * i + 6])
        out.append(whole + frac / _FP1632_SCALE)
    return tuple(out)


def encode_reals(values: tuple[float, ...], number_format: int) -> bytes:
    """Inverse of :func:`decode_reals` (fixed-point values are rounded to the nearest step)."""
    if number_format == 0:
        return struct.pack(f">{len(values)}f", *values)
    if number_format == 1:
        return struct.pack(f">{len(values)}i", *(round(v * _FP1220_SCALE) for v in values))
    if number_format == 3:
        return struct.pack(f">{len(values)}d", *values)
    out = bytearray()
    for v in values:
        raw = round(v * _FP1632_SCALE)
        out += struct.pack(">Ih", raw & 0xFFFFFFFF, raw >> 32)
    return bytes(out)


def real_size(number_format: int) -> int:
    """Bytes per value of a number format."""
    try:
        return (4, 4, 6, 8)[number_format]
    except IndexError:
        raise ProtocolError(f"unknown Xsens number format {number_format}") from None
