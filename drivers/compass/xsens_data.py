"""Xsens measurement payloads: legacy MTData (0x32) with its mode/settings, and MTData2 (0x36).

Legacy MTData has no self-description: its layout follows the OutputMode (2 bytes) and
OutputSettings (4 bytes) the device was configured with, so the codec needs a
:class:`LegacyOutputConfig`. MTData2 is a list of ``DataID(u16) Size(u8) Data`` packets
that describe themselves; unknown packets are kept and skipped.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from drivers.compass.xsens import (
    EulerDeg,
    Mid,
    Reference,
    XsensFrame,
    decode_reals,
    encode_reals,
    quaternion_to_euler_deg,
    real_size,
)
from drivers.errors import ProtocolError

# OutputMode bits (legacy MTi/MTx).
MODE_TEMPERATURE = 0x0001
MODE_CALIBRATED = 0x0002
MODE_ORIENTATION = 0x0004
MODE_AUXILIARY = 0x0008
MODE_POSITION = 0x0010
MODE_VELOCITY = 0x0020
MODE_STATUS = 0x0800
MODE_RAW_GPS = 0x1000
MODE_RAW_INERTIAL = 0x4000

# OutputSettings bits.
SETTINGS_SAMPLE_COUNTER = 0x00000001
SETTINGS_ORIENT_MASK = 0x0000000C
SETTINGS_ORIENT_QUATERNION = 0x00000000
SETTINGS_ORIENT_EULER = 0x00000004
SETTINGS_ORIENT_MATRIX = 0x00000008
SETTINGS_NO_ACC = 0x00000010
SETTINGS_NO_GYR = 0x00000020
SETTINGS_NO_MAG = 0x00000040
SETTINGS_FORMAT_MASK = 0x00000300
SETTINGS_NO_AIN1 = 0x00000400
SETTINGS_NO_AIN2 = 0x00000800
SETTINGS_NED = 0x80000000


@dataclass(frozen=True, slots=True)
class LegacyOutputConfig:
    """OutputMode + OutputSettings of a legacy MTi; the default is Euler + sample counter."""

    mode: int = MODE_ORIENTATION
    settings: int = SETTINGS_ORIENT_EULER | SETTINGS_SAMPLE_COUNTER

    @property
    def number_format(self) -> int:
        """0 float32, 1 fixed 12.20 (the only two legacy formats)."""
        return (self.settings & SETTINGS_FORMAT_MASK) >> 8

    @property
    def reference(self) -> Reference:
        """Legacy MTi reference frame: north-west-up unless the NED bit is set."""
        return "NED" if self.settings & SETTINGS_NED else "NWU"

    def check(self) -> None:
        """Reject configurations this codec cannot lay out."""
        if self.mode & (MODE_RAW_GPS | MODE_RAW_INERTIAL):
            raise ProtocolError("raw inertial/GPS output modes are not supported; use calibrated data")
        if not self.mode & MODE_ORIENTATION:
            raise ProtocolError("OutputMode has no orientation bit: no attitude to read")
        if self.settings & SETTINGS_ORIENT_MASK == SETTINGS_ORIENT_MATRIX:
            raise ProtocolError("orientation matrix output is not supported; configure Euler or quaternion")
        if self.number_format not in (0, 1):
            raise ProtocolError(f"legacy number format {self.number_format} is not float32 or fixed 12.20")

    def layout(self) -> tuple[int, int, int]:
        """(bytes before orientation, orientation value count, bytes after orientation)."""
        self.check()
        size = real_size(self.number_format)
        before = 0
        if self.mode & MODE_TEMPERATURE:
            before += size
        if self.mode & MODE_CALIBRATED:
            for flag in (SETTINGS_NO_ACC, SETTINGS_NO_GYR, SETTINGS_NO_MAG):
                if not self.settings & flag:
                    before += 3 * size
        quaternion = self.settings & SETTINGS_ORIENT_MASK == SETTINGS_ORIENT_QUATERNION
        after = 0
        if self.mode & MODE_AUXILIARY:
            after += sum(2 for flag in (SETTINGS_NO_AIN1, SETTINGS_NO_AIN2) if not self.settings & flag)
        if self.mode & MODE_POSITION:
            after += 3 * size
        if self.mode & MODE_VELOCITY:
            after += 3 * size
        if self.mode & MODE_STATUS:
            after += 1
        if self.settings & 0x3 == SETTINGS_SAMPLE_COUNTER:
            after += 2
        return before, 4 if quaternion else 3, after

    def encode_mode(self) -> XsensFrame:
        """SetOutputMode frame."""
        return XsensFrame(Mid.OUTPUT_MODE, struct.pack(">H", self.mode))

    def encode_settings(self) -> XsensFrame:
        """SetOutputSettings frame."""
        return XsensFrame(Mid.OUTPUT_SETTINGS, struct.pack(">I", self.settings))


@dataclass(frozen=True, slots=True)
class MtData:
    """Legacy MTData: orientation (Euler or quaternion) plus an optional sample counter.

    Fields other than orientation and the counter are carried as opaque bytes so that
    encoding reproduces the frame.

    Attributes:
        orientation: ``(roll, pitch, yaw)`` degrees, or a quaternion ``(w, x, y, z)``.
        sample_counter: the 16-bit counter, or None when not configured.
        prefix: temperature/calibrated bytes before the orientation.
        suffix: auxiliary/position/velocity/status bytes after it (counter excluded).
    """

    orientation: tuple[float, ...]
    sample_counter: int | None = None
    prefix: bytes = b""
    suffix: bytes = b""

    @classmethod
    def decode(cls, data: bytes, config: LegacyOutputConfig) -> MtData:
        """Decode a payload laid out by ``config``.

        Raises:
            ProtocolError: the payload length does not match the configuration.
        """
        before, count, after = config.layout()
        size = real_size(config.number_format)
        expected = before + count * size + after
        if len(data) != expected:
            raise ProtocolError(
                f"MTData of {len(data)} bytes, but mode 0x{config.mode:04X} / settings "
                f"0x{config.settings:08X} give {expected}: check the configured output"
            )
        orient_end = before + count * size
        orientation = decode_reals(data[before:orient_end], config.number_format, count)
        counter = None
        suffix = data[orient_end:]
        if config.settings & 0x3 == SETTINGS_SAMPLE_COUNTER:
            (counter,) = struct.unpack(">H", suffix[-2:])
            suffix = suffix[:-2]
        return cls(orientation, counter, data[:before], suffix)

    def encode(self, config: LegacyOutputConfig) -> XsensFrame:
        """The MTData frame for ``config``."""
        data = self.prefix + encode_reals(self.orientation, config.number_format) + self.suffix
        if config.settings & 0x3 == SETTINGS_SAMPLE_COUNTER:
            data += struct.pack(">H", (self.sample_counter or 0) & 0xFFFF)
        return XsensFrame(Mid.MT_DATA, data)

    def euler(self, config: LegacyOutputConfig) -> EulerDeg:
        """Euler angles in the configured reference frame."""
        if len(self.orientation) == 4:
            roll, pitch, yaw = quaternion_to_euler_deg(*self.orientation)
        else:
            roll, pitch, yaw = self.orientation
        return EulerDeg(roll, pitch, yaw, config.reference)


# MTData2 data identifiers.
ID_PACKET_COUNTER = 0x1020
ID_SAMPLE_TIME_FINE = 0x1060
ID_QUATERNION = 0x2010
ID_EULER = 0x2030
ID_STATUS_WORD = 0xE020
_REFERENCES: dict[int, Reference] = {0x0: "ENU", 0x4: "NED", 0x8: "NWU"}


@dataclass(frozen=True, slots=True)
class MtData2Packet:
    """One ``DataID Size Data`` element of MTData2."""

    data_id: int
    payload: bytes


@dataclass(frozen=True, slots=True)
class MtData2:
    """MTData2: a sequence of self-describing packets."""

    packets: tuple[MtData2Packet, ...]

    @classmethod
    def decode(cls, data: bytes) -> MtData2:
        """Split a payload into packets.

        Raises:
            ProtocolError: a packet runs past the end of the payload.
        """
        packets = []
        i = 0
        while i < len(data):
            if i + 3 > len(data):
                raise ProtocolError(f"MTData2 packet header truncated at byte {i}")
            data_id, size = struct.unpack(">HB", data[i : i + 3])
            if i + 3 + size > len(data):
                raise ProtocolError(f"MTData2 packet 0x{data_id:04X} of {size} bytes runs past the payload")
            packets.append(MtData2Packet(data_id, data[i + 3 : i + 3 + size]))
            i += 3 + size
        return cls(tuple(packets))

    def encode(self) -> XsensFrame:
        """The MTData2 frame."""
        data = bytearray()
        for p in self.packets:
            if len(p.payload) > 0xFF:
                raise ProtocolError(f"MTData2 packet 0x{p.data_id:04X} exceeds 255 bytes")
            data += struct.pack(">HB", p.data_id, len(p.payload)) + p.payload
        return XsensFrame(Mid.MT_DATA2, bytes(data))

    def find(self, data_id: int, mask: int = 0xFFF0) -> MtData2Packet | None:
        """First packet whose id matches ``data_id`` under ``mask`` (default ignores format bits)."""
        for p in self.packets:
            if p.data_id & mask == data_id & mask:
                return p
        return None

    @property
    def packet_counter(self) -> int | None:
        """PacketCounter (0x1020), or None."""
        p = self.find(ID_PACKET_COUNTER, 0xFFFF)
        return struct.unpack(">H", p.payload)[0] if p is not None and len(p.payload) == 2 else None

    def euler(self) -> EulerDeg | None:
        """Euler angles from an EulerAngles (0x203x) or Quaternion (0x201x) packet, or None.

        Raises:
            ProtocolError: the orientation packet has an impossible size or frame.
        """
        for p in self.packets:
            group = p.data_id & 0xFFF0
            if group not in (ID_EULER, ID_QUATERNION):
                continue
            reference = _REFERENCES.get(p.data_id & 0x000C)
            if reference is None:
                raise ProtocolError(f"MTData2 0x{p.data_id:04X}: unknown reference frame bits")
            fmt = p.data_id & 0x0003
            if group == ID_EULER:
                roll, pitch, yaw = decode_reals(p.payload, fmt, 3)
            else:
                roll, pitch, yaw = quaternion_to_euler_deg(*decode_reals(p.payload, fmt, 4))
            return EulerDeg(roll, pitch, yaw, reference)
        return None


def mtdata2_euler(euler: EulerDeg, packet_counter: int | None = None, number_format: int = 0) -> MtData2:
    """Build an MTData2 with an optional PacketCounter and an EulerAngles packet."""
    frame_bits = {v: k for k, v in _REFERENCES.items()}[euler.reference]
    packets = []
    if packet_counter is not None:
        packets.append(MtData2Packet(ID_PACKET_COUNTER, struct.pack(">H", packet_counter & 0xFFFF)))
    values = (euler.roll_deg, euler.pitch_deg, euler.yaw_deg)
    packets.append(MtData2Packet(ID_EULER | frame_bits | number_format, encode_reals(values, number_format)))
    return MtData2(tuple(packets))
