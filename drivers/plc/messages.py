"""PLC commands and telemetry in SI units, and their register images (sans-I/O).

A register image is ``dict[(unit, address), value]`` for one table (holding or input);
the driver fills it from Modbus reads, the emulator from its datastore. Unit conversions
(mm/s, 0.1 deg) happen here and nowhere else.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from drivers.plc.gps import GpsFix, fix_from_registers, registers_from_fix
from drivers.plc.registers import (
    COMMAND_FIELDS,
    NMEA_TEXT_REGISTERS,
    TELEMETRY_FIELDS,
    PlcRegisterMap,
    from_words,
    to_words,
)

RegisterImage = dict[tuple[int, int], int]


class PlcControl(enum.IntFlag):
    """The ``control`` command word."""

    ENABLE = 0x0001
    ESTOP = 0x0002


class ArmMode(enum.IntFlag):
    """The ``arm_mode`` command word: which target registers are valid."""

    FRONT_TARGET = 0x0001
    REAR_TARGET = 0x0002


class PlcStatus(enum.IntFlag):
    """The ``status`` telemetry word."""

    ENABLED = 0x0001
    ESTOP = 0x0002
    WATCHDOG_TRIPPED = 0x0004
    TRACKS_MOVING = 0x0008
    GPS_FIX = 0x0010
    ARMS_AT_TARGET = 0x0020


class PlcFault(enum.IntFlag):
    """The ``faults`` telemetry word."""

    LEFT_MOTOR = 0x0001
    RIGHT_MOTOR = 0x0002
    FRONT_ARM = 0x0004
    REAR_ARM = 0x0008
    PLC2_LINK = 0x0010
    PLC3_LINK = 0x0020
    PLC4_LINK = 0x0040
    INFRARED = 0x0080


def _mm(value_mps: float) -> int:
    return round(value_mps * 1000.0)


def _ddeg(value_rad: float) -> int:
    return round(math.degrees(value_rad) * 10.0)


def _rad(ddeg: int) -> float:
    return math.radians(ddeg / 10.0)


@dataclass(frozen=True, slots=True)
class PlcCommands:
    """Everything the PC commands, decoded to SI.

    Attributes:
        left_speed_mps, right_speed_mps: track setpoints, forward positive.
        front_arm_target_rad, rear_arm_target_rad: arm targets, or None (jog/hold).
        front_arm_jog, rear_arm_jog: -1, 0 or +1.
        camera: selected camera 1..3.
        enabled: drive enable; False or ``estop`` stops everything.
        estop: emergency stop requested.
        heartbeat: the counter the PLC watchdog watches.
    """

    left_speed_mps: float = 0.0
    right_speed_mps: float = 0.0
    front_arm_target_rad: float | None = None
    rear_arm_target_rad: float | None = None
    front_arm_jog: int = 0
    rear_arm_jog: int = 0
    camera: int = 1
    enabled: bool = False
    estop: bool = False
    heartbeat: int = 0

    def check(self) -> None:
        """Raise ValueError for values no register can carry."""
        for name in ("left_speed_mps", "right_speed_mps"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be finite")
        for name in ("front_arm_target_rad", "rear_arm_target_rad"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and abs(v) <= math.pi):
                raise ValueError(f"{name} must be within [-pi, pi], got {v}")
        if self.front_arm_jog not in (-1, 0, 1) or self.rear_arm_jog not in (-1, 0, 1):
            raise ValueError("arm jog must be -1, 0 or +1")
        if self.camera not in (1, 2, 3):
            raise ValueError(f"camera must be 1..3, got {self.camera}")

    def values(self) -> dict[str, int]:
        """Register values by command field name."""
        self.check()
        mode = ArmMode(0)
        if self.front_arm_target_rad is not None:
            mode |= ArmMode.FRONT_TARGET
        if self.rear_arm_target_rad is not None:
            mode |= ArmMode.REAR_TARGET
        control = PlcControl(0)
        if self.enabled:
            control |= PlcControl.ENABLE
        if self.estop:
            control |= PlcControl.ESTOP
        return {
            "control": int(control),
            "camera_select": self.camera,
            "heartbeat": self.heartbeat & 0xFFFF,
            "left_speed_mm_s": _mm(self.left_speed_mps),
            "right_speed_mm_s": _mm(self.right_speed_mps),
            "front_arm_target_ddeg": _ddeg(self.front_arm_target_rad or 0.0),
            "rear_arm_target_ddeg": _ddeg(self.rear_arm_target_rad or 0.0),
            "front_arm_jog": self.front_arm_jog,
            "rear_arm_jog": self.rear_arm_jog,
            "arm_mode": int(mode),
        }

    @classmethod
    def from_values(cls, v: dict[str, int]) -> PlcCommands:
        """Decode field values (as read back from holding registers); tolerant of junk."""
        mode = ArmMode(v["arm_mode"] & 0x3)
        control = PlcControl(v["control"] & 0x3)

        def jog(x: int) -> int:
            return (x > 0) - (x < 0)

        return cls(
            left_speed_mps=v["left_speed_mm_s"] / 1000.0,
            right_speed_mps=v["right_speed_mm_s"] / 1000.0,
            front_arm_target_rad=_rad(v["front_arm_target_ddeg"]) if ArmMode.FRONT_TARGET in mode else None,
            rear_arm_target_rad=_rad(v["rear_arm_target_ddeg"]) if ArmMode.REAR_TARGET in mode else None,
            front_arm_jog=jog(v["front_arm_jog"]),
            rear_arm_jog=jog(v["rear_arm_jog"]),
            camera=v["camera_select"],
            enabled=PlcControl.ENABLE in control,
            estop=PlcControl.ESTOP in control,
            heartbeat=v["heartbeat"],
        )


@dataclass(frozen=True, slots=True)
class PlcTelemetry:
    """One poll's worth of PLC telemetry, in SI.

    Attributes:
        host_stamp_ns: driver clock when the poll completed (the emulator's clock there).
        left_count, right_count: raw cumulative encoder counts, uint32 (wrap at 2**32;
            difference them modulo 2**32).
        left_speed_mps, right_speed_mps: measured main motor (track) speeds.
        front_arm_rad, rear_arm_rad: arm angles.
        ir_counts: raw A/D counts of the infrared ring (see :mod:`drivers.plc.infrared`).
        camera: active camera 1..3.
        status: :class:`PlcStatus` bits; faults: :class:`PlcFault` bits.
        gps: the latest fix from PLC4, or None.

    The units are read one request after the other, so fields of different PLCs may be
    one PLC scan apart (e.g. ``status`` from unit 1 a scan older than the speeds of unit 2).
    """

    host_stamp_ns: int
    left_count: int
    right_count: int
    left_speed_mps: float
    right_speed_mps: float
    front_arm_rad: float
    rear_arm_rad: float
    ir_counts: tuple[int, ...]
    camera: int
    status: int
    faults: int
    gps: GpsFix | None = None


def pack(rmap: PlcRegisterMap, table: str, values: dict[str, int | list[int]]) -> RegisterImage:
    """Field values -> register image (``table`` is ``commands`` or ``telemetry``).

    Raises:
        ValueError: a value does not fit its field.
    """
    refs, specs = (
        (rmap.commands, COMMAND_FIELDS) if table == "commands" else (rmap.telemetry, TELEMETRY_FIELDS)
    )
    image: RegisterImage = {}
    for name, value in values.items():
        ref, spec = refs[name], specs[name]
        n = rmap.words(name)
        if isinstance(value, list):
            if len(value) != n:
                raise ValueError(f"{name} needs {n} registers, got {len(value)}")
            regs = [v & 0xFFFF for v in value]
        else:
            try:
                regs = to_words(value, n, spec.signed, rmap.word_order)
            except ValueError as exc:
                raise ValueError(f"{name}: {exc}") from exc
        for i, r in enumerate(regs):
            image[(ref.unit, ref.address + i)] = r
    return image


def unpack(rmap: PlcRegisterMap, table: str, image: RegisterImage, name: str) -> int:
    """One scalar field from a register image (KeyError when it was not read)."""
    refs, specs = (
        (rmap.commands, COMMAND_FIELDS) if table == "commands" else (rmap.telemetry, TELEMETRY_FIELDS)
    )
    ref = refs[name]
    regs = [image[(ref.unit, ref.address + i)] for i in range(rmap.words(name))]
    return from_words(regs, specs[name].signed, rmap.word_order)


def unpack_list(rmap: PlcRegisterMap, table: str, image: RegisterImage, name: str) -> list[int]:
    """A multi-register field (``ir_counts``, ``gps_nmea_text``) as raw registers."""
    ref = (rmap.commands if table == "commands" else rmap.telemetry)[name]
    return [image[(ref.unit, ref.address + i)] for i in range(rmap.words(name))]


def encode_commands(rmap: PlcRegisterMap, cmds: PlcCommands) -> RegisterImage:
    """Commands -> holding-register image."""
    return pack(rmap, "commands", dict(cmds.values()))


def decode_commands(rmap: PlcRegisterMap, image: RegisterImage) -> PlcCommands:
    """Holding-register image -> commands."""
    return PlcCommands.from_values({name: unpack(rmap, "commands", image, name) for name in COMMAND_FIELDS})


def text_to_registers(text: str) -> list[int]:
    """ASCII sentence -> ``NMEA_TEXT_REGISTERS`` registers (two chars each, high byte first)."""
    raw = text.encode("ascii")
    if len(raw) > 2 * NMEA_TEXT_REGISTERS:
        raise ValueError(f"NMEA text of {len(raw)} characters exceeds {2 * NMEA_TEXT_REGISTERS}")
    raw = raw.ljust(2 * NMEA_TEXT_REGISTERS, b"\0")
    return [(raw[i] << 8) | raw[i + 1] for i in range(0, len(raw), 2)]


def registers_to_text(regs: list[int], length: int) -> str:
    """Inverse of :func:`text_to_registers`; non-ASCII bytes become U+FFFD."""
    raw = b"".join(bytes([(r >> 8) & 0xFF, r & 0xFF]) for r in regs)
    return raw[: max(0, min(length, len(raw)))].decode("ascii", errors="replace")


def encode_telemetry(rmap: PlcRegisterMap, t: PlcTelemetry, nmea_text: str = "") -> RegisterImage:
    """Telemetry -> input-register image (the emulator's side).

    Raises:
        ValueError: a value does not fit its register (e.g. more IR values than ``ir_count``).
    """
    if len(t.ir_counts) != rmap.ir_count:
        raise ValueError(f"{len(t.ir_counts)} infrared values for a map of {rmap.ir_count}")
    values: dict[str, int | list[int]] = {
        "status": t.status,
        "faults": t.faults,
        "camera_active": t.camera,
        "left_count": t.left_count & 0xFFFFFFFF,
        "right_count": t.right_count & 0xFFFFFFFF,
        "left_speed_mm_s": _mm(t.left_speed_mps),
        "right_speed_mm_s": _mm(t.right_speed_mps),
        "ir_counts": list(t.ir_counts),
        "front_arm_ddeg": _ddeg(t.front_arm_rad),
        "rear_arm_ddeg": _ddeg(t.rear_arm_rad),
    }
    if rmap.gps == "registers" and t.gps is not None:
        lat, lon, quality, sats, alt = registers_from_fix(t.gps)
        values |= {
            "gps_lat_e7": lat,
            "gps_lon_e7": lon,
            "gps_quality": quality,
            "gps_satellites": sats,
            "gps_altitude_dm": alt,
        }
    if rmap.gps == "nmea":
        values |= {"gps_nmea_length": len(nmea_text), "gps_nmea_text": text_to_registers(nmea_text)}
    return pack(rmap, "telemetry", values)


def decode_telemetry(
    rmap: PlcRegisterMap, image: RegisterImage, stamp_ns: int, gps: GpsFix | None
) -> PlcTelemetry:
    """Input-register image -> telemetry (GPS resolved by the caller, see ``decode_gps_*``)."""

    def u(name: str) -> int:
        return unpack(rmap, "telemetry", image, name)

    return PlcTelemetry(
        host_stamp_ns=stamp_ns,
        left_count=u("left_count"),
        right_count=u("right_count"),
        left_speed_mps=u("left_speed_mm_s") / 1000.0,
        right_speed_mps=u("right_speed_mm_s") / 1000.0,
        front_arm_rad=_rad(u("front_arm_ddeg")),
        rear_arm_rad=_rad(u("rear_arm_ddeg")),
        ir_counts=tuple(unpack_list(rmap, "telemetry", image, "ir_counts")),
        camera=u("camera_active"),
        status=u("status"),
        faults=u("faults"),
        gps=gps,
    )


def decode_gps_registers(rmap: PlcRegisterMap, image: RegisterImage, stamp_ns: int) -> GpsFix:
    """Position registers -> fix (ValueError for an impossible position)."""

    def u(name: str) -> int:
        return unpack(rmap, "telemetry", image, name)

    return fix_from_registers(
        u("gps_lat_e7"),
        u("gps_lon_e7"),
        u("gps_quality"),
        u("gps_satellites"),
        u("gps_altitude_dm"),
        stamp_ns,
    )


def decode_gps_text(rmap: PlcRegisterMap, image: RegisterImage) -> str:
    """The forwarded NMEA sentence text."""
    length = unpack(rmap, "telemetry", image, "gps_nmea_length")
    return registers_to_text(unpack_list(rmap, "telemetry", image, "gps_nmea_text"), length)
