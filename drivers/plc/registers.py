"""The PLC bus register map (documented in docs/plc-registers.md), configurable.

PLC1..PLC4 are Modbus RTU unit ids on one line (PLC1 relays to 2..4 over RS-485). Commands
live in holding registers (function 16 writes), telemetry in input registers (function 4
reads). Every field is a named :class:`RegisterRef` (unit, address); its width and
signedness are fixed by its meaning (``COMMAND_FIELDS`` / ``TELEMETRY_FIELDS``), so a map
only moves fields around. A map written in a settings file (the ``[plc]`` table) is read by
``server.devices.plc_map`` with the project's one settings mechanism; here the map checks
its own consistency (overlaps, widths), naming the key.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Literal

from drivers.errors import quote
from drivers.plc.infrared import AdcConfig

WordOrder = Literal["high_first", "low_first"]
GpsMode = Literal["registers", "nmea", "none"]
MAX_READ_REGISTERS = 125  # Modbus limit for one function 3/4 read
NMEA_TEXT_REGISTERS = 41  # 82 characters, two per register, high byte first


class RegisterMapError(ValueError):
    """An invalid register map; the message names the offending key."""


@dataclass(frozen=True, slots=True)
class RegisterRef:
    """Where a field starts: Modbus unit id and register address."""

    unit: int
    address: int


@dataclass(frozen=True, slots=True)
class FieldSpec:
    """Width (registers) and signedness of a field, plus its default location."""

    words: int
    signed: bool
    default: RegisterRef
    doc: str


COMMAND_FIELDS: dict[str, FieldSpec] = {
    "control": FieldSpec(1, False, RegisterRef(1, 0), "bit0 enable, bit1 e-stop (see PlcControl)"),
    "camera_select": FieldSpec(1, False, RegisterRef(1, 1), "camera 1..3"),
    "heartbeat": FieldSpec(1, False, RegisterRef(2, 0), "counter; PLC2 zeroes the tracks when it stalls"),
    "left_speed_mm_s": FieldSpec(1, True, RegisterRef(2, 1), "left track setpoint, mm/s"),
    "right_speed_mm_s": FieldSpec(1, True, RegisterRef(2, 2), "right track setpoint, mm/s"),
    "front_arm_target_ddeg": FieldSpec(1, True, RegisterRef(3, 0), "front arm target, 0.1 deg"),
    "rear_arm_target_ddeg": FieldSpec(1, True, RegisterRef(3, 1), "rear arm target, 0.1 deg"),
    "front_arm_jog": FieldSpec(1, True, RegisterRef(3, 2), "front arm jog -1/0/+1"),
    "rear_arm_jog": FieldSpec(1, True, RegisterRef(3, 3), "rear arm jog -1/0/+1"),
    "arm_mode": FieldSpec(1, False, RegisterRef(3, 4), "bit0 front target valid, bit1 rear target valid"),
}

TELEMETRY_FIELDS: dict[str, FieldSpec] = {
    "status": FieldSpec(1, False, RegisterRef(1, 0), "status word (PlcStatus)"),
    "faults": FieldSpec(1, False, RegisterRef(1, 1), "fault word (PlcFault)"),
    "camera_active": FieldSpec(1, False, RegisterRef(1, 2), "selected camera 1..3"),
    "left_count": FieldSpec(2, False, RegisterRef(2, 0), "left encoder, uint32, wraps"),
    "right_count": FieldSpec(2, False, RegisterRef(2, 2), "right encoder, uint32, wraps"),
    "left_speed_mm_s": FieldSpec(1, True, RegisterRef(2, 4), "left motor speed, mm/s"),
    "right_speed_mm_s": FieldSpec(1, True, RegisterRef(2, 5), "right motor speed, mm/s"),
    "ir_counts": FieldSpec(0, False, RegisterRef(2, 6), "infrared A/D counts, ir_count registers"),
    "front_arm_ddeg": FieldSpec(1, True, RegisterRef(3, 0), "front arm angle, 0.1 deg"),
    "rear_arm_ddeg": FieldSpec(1, True, RegisterRef(3, 1), "rear arm angle, 0.1 deg"),
    "gps_lat_e7": FieldSpec(2, True, RegisterRef(4, 0), "latitude, int32, 1e-7 deg"),
    "gps_lon_e7": FieldSpec(2, True, RegisterRef(4, 2), "longitude, int32, 1e-7 deg"),
    "gps_quality": FieldSpec(1, False, RegisterRef(4, 4), "GGA fix quality"),
    "gps_satellites": FieldSpec(1, False, RegisterRef(4, 5), "satellites used"),
    "gps_altitude_dm": FieldSpec(1, True, RegisterRef(4, 6), "altitude, decimetres"),
    "gps_nmea_length": FieldSpec(1, False, RegisterRef(4, 7), "characters in gps_nmea_text"),
    "gps_nmea_text": FieldSpec(NMEA_TEXT_REGISTERS, False, RegisterRef(4, 8), "last sentence, 2 chars/reg"),
}

GPS_REGISTER_FIELDS = ("gps_lat_e7", "gps_lon_e7", "gps_quality", "gps_satellites", "gps_altitude_dm")
GPS_NMEA_FIELDS = ("gps_nmea_length", "gps_nmea_text")


def default_refs(specs: Mapping[str, FieldSpec]) -> dict[str, RegisterRef]:
    return {name: spec.default for name, spec in specs.items()}


@dataclass(frozen=True)
class PlcRegisterMap:
    """A complete register map plus the bus parameters that go with it.

    Attributes:
        commands: holding-register location of every ``COMMAND_FIELDS`` entry.
        telemetry: input-register location of every ``TELEMETRY_FIELDS`` entry.
        word_order: 32-bit values as two registers, ``high_first`` (default) or ``low_first``.
        ir_count: number of infrared sensors in the ring (``ir_counts`` registers).
        adc: the A/D converter reading the infrared sensors.
        gps: ``registers`` (position registers), ``nmea`` (forwarded text) or ``none``
            (PLC4 absent: unit 4 is never polled).
        gps_poll_divider: PLC4 is read every N-th poll (a receiver updates at ~1 Hz).
        watchdog_timeout_ms: the heartbeat must change within this time or PLC2 stops.
        max_track_speed_mm_s: setpoints beyond this are refused by the driver.
    """

    commands: dict[str, RegisterRef] = field(default_factory=lambda: default_refs(COMMAND_FIELDS))
    telemetry: dict[str, RegisterRef] = field(default_factory=lambda: default_refs(TELEMETRY_FIELDS))
    word_order: WordOrder = "high_first"
    ir_count: int = 8
    adc: AdcConfig = field(default_factory=AdcConfig)
    gps: GpsMode = "registers"
    gps_poll_divider: int = 10
    watchdog_timeout_ms: int = 250
    max_track_speed_mm_s: int = 1500

    def __post_init__(self) -> None:
        self.check()

    def words(self, name: str) -> int:
        """Register count of a field."""
        spec = COMMAND_FIELDS.get(name) or TELEMETRY_FIELDS[name]
        return self.ir_count if name == "ir_counts" else spec.words

    def telemetry_fields(self, include_gps: bool = True) -> list[str]:
        """Telemetry fields that are polled (GPS fields per ``gps`` mode)."""
        names = []
        for name in TELEMETRY_FIELDS:
            if name in GPS_REGISTER_FIELDS and (self.gps != "registers" or not include_gps):
                continue
            if name in GPS_NMEA_FIELDS and (self.gps != "nmea" or not include_gps):
                continue
            names.append(name)
        return names

    def check(self) -> None:
        """Raise :class:`RegisterMapError` naming the key when the map is inconsistent."""
        if self.word_order not in ("high_first", "low_first"):
            raise RegisterMapError(f"plc.word_order: {quote(self.word_order)} is not high_first or low_first")
        if self.gps not in ("registers", "nmea", "none"):
            raise RegisterMapError(f"plc.gps: {quote(self.gps)} is not registers, nmea or none")
        if not 0 <= self.ir_count <= 64:
            raise RegisterMapError(f"plc.ir_count: {self.ir_count} outside 0..64")
        if self.gps_poll_divider < 1:
            raise RegisterMapError(f"plc.gps_poll_divider: {self.gps_poll_divider} must be >= 1")
        if self.watchdog_timeout_ms < 10:
            raise RegisterMapError(f"plc.watchdog_timeout_ms: {self.watchdog_timeout_ms} must be >= 10")
        if not 1 <= self.max_track_speed_mm_s <= 32767:
            raise RegisterMapError(f"plc.max_track_speed_mm_s: {self.max_track_speed_mm_s} outside 1..32767")
        for table, refs, specs in (
            ("commands", self.commands, COMMAND_FIELDS),
            ("telemetry", self.telemetry, TELEMETRY_FIELDS),
        ):
            missing = set(specs) - set(refs)
            extra = set(refs) - set(specs)
            if missing or extra:
                raise RegisterMapError(
                    f"plc.{table}: missing {sorted(missing)}, unknown {sorted(extra)}"
                    if missing
                    else f"plc.{table}: unknown fields {sorted(extra)}"
                )
            used: dict[tuple[int, int], str] = {}
            for name, ref in refs.items():
                if not 1 <= ref.unit <= 247:
                    raise RegisterMapError(f"plc.{table}.{name}.unit: {ref.unit} outside 1..247")
                n = self.words(name)
                if not (ref.address >= 0 and ref.address + n <= 0x10000):
                    raise RegisterMapError(f"plc.{table}.{name}.address: {ref.address} outside 0..65535")
                for a in range(ref.address, ref.address + n):
                    other = used.setdefault((ref.unit, a), name)
                    if other != name:
                        raise RegisterMapError(
                            f"plc.{table}.{name}: register {a} of unit {ref.unit} overlaps {other}"
                        )
        for unit, start, count in self.read_spans(self.telemetry_fields()):
            if count > MAX_READ_REGISTERS:
                raise RegisterMapError(
                    f"plc.telemetry: unit {unit} spans {count} registers from {start}; "
                    f"one read is limited to {MAX_READ_REGISTERS}"
                )

    def read_spans(self, names: Iterable[str], table: str = "telemetry") -> list[tuple[int, int, int]]:
        """``(unit, start, count)`` covering ``names``, one span per unit."""
        refs = self.telemetry if table == "telemetry" else self.commands
        lo: dict[int, int] = {}
        hi: dict[int, int] = {}
        for name in names:
            ref = refs[name]
            end = ref.address + self.words(name)
            lo[ref.unit] = min(lo.get(ref.unit, ref.address), ref.address)
            hi[ref.unit] = max(hi.get(ref.unit, end), end)
        return [(unit, lo[unit], hi[unit] - lo[unit]) for unit in sorted(lo)]


# --- register <-> value packing ------------------------------------------------------------


def to_words(value: int, words: int, signed: bool, order: WordOrder) -> list[int]:
    """Pack an integer into ``words`` 16-bit registers.

    Raises:
        ValueError: the value does not fit (never silently truncated).
    """
    bits = 16 * words
    lo, hi = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if signed else (0, (1 << bits) - 1)
    if not lo <= value <= hi:
        raise ValueError(f"{value} does not fit {'signed' if signed else 'unsigned'} {bits} bits")
    raw = value & ((1 << bits) - 1)
    regs = [(raw >> (16 * i)) & 0xFFFF for i in reversed(range(words))]
    return regs if order == "high_first" else regs[::-1]


def from_words(regs: list[int], signed: bool, order: WordOrder) -> int:
    """Inverse of :func:`to_words`."""
    ordered = regs if order == "high_first" else regs[::-1]
    raw = 0
    for r in ordered:
        raw = (raw << 16) | (r & 0xFFFF)
    bits = 16 * len(regs)
    if signed and raw >= 1 << (bits - 1):
        raw -= 1 << bits
    return raw
