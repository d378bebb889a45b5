"""SCIP 2.0 messages of the Hokuyo URG-04LX: one frozen dataclass per message, status meanings.

Host -> sensor commands know how to ``encode()`` themselves; sensor -> host replies are
produced by :class:`drivers.laser.codec.ScipParser`. Steps index the 1024-per-turn slit
(0..768 on the URG-04LX; 44..725 is the specified detection range, 384 is straight ahead).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
import numpy.typing as npt

from drivers.errors import DeviceStatusError, ProtocolError

MAX_STEP = 768
AMIN, AMAX, AFRT, ARES = 44, 725, 384, 1024
#: Decoded range values below this are error codes, not distances (URG-04LX table).
MIN_VALID_MM = 20
VALID_BAUDS = (19200, 38400, 57600, 115200, 250000, 500000, 750000)
SCAN_COMMANDS = ("GD", "GS", "MD", "MS")
_STRING_OK = re.compile(rb"[A-Za-z0-9 ._+@]*")

#: Meanings of error codes inside URG-04LX range data.
RANGE_ERROR_MEANINGS = {
    0: "detected object is possibly at 22 m",
    1: "reflected light has low intensity",
    2: "reflected light has low intensity",
    6: "others",
    7: "distance data on the preceding and succeeding steps have errors",
    8: "intensity difference of two waves",
    9: "the same step had error in the last two scans",
    18: "error reading due to strong reflective object",
    19: "non-measurable step",
    **{code: "others" for code in range(10, 18)},
}

_COMMON_STATUS = {
    "0A": "unable to create transmission data or reply internally",
    "0B": "buffer shortage, or a command already being processed was repeated",
    "0C": "insufficient parameters (1)",
    "0D": "undefined command (1)",
    "0E": "undefined command (2)",
    "0F": "insufficient parameters (2)",
    "0G": "string longer than 16 letters",
    "0H": "string has invalid letters",
    "0I": "sensor is in firmware update mode",
    "0L": "sensor is in an abnormal state",
    "0M": "sensor is unstable",
    "E": "command not understood in SCIP 1.1 mode (send SCIP2.0 first)",
}
_SCAN_STATUS = {
    "01": "starting step has a non-numeric value",
    "02": "end step has a non-numeric value",
    "03": "cluster count has a non-numeric value",
    "04": "end step is out of range",
    "05": "end step is smaller than the starting step",
    "06": "scan interval has a non-numeric value",
    "07": "number of scans has a non-numeric value",
    "10": "laser is off (send BM first)",
    "98": "resumption of processing after confirming normal laser operation",
}
_COMMAND_STATUS: dict[str, dict[str, str]] = {
    "BM": {"01": "unable to control the laser due to a malfunction", "02": "laser is already on"},
    "TM": {
        "01": "invalid control code",
        "02": "adjust mode requested while already in adjust mode",
        "03": "adjust mode end requested while not in adjust mode",
        "04": "time requested while not in adjust mode",
    },
    "SS": {
        "01": "bit rate has a non-numeric value",
        "02": "invalid bit rate",
        "03": "sensor is already running at that bit rate",
        "04": "bit rate not compatible with the sensor",
    },
    "CR": {
        "01": "invalid speed parameter",
        "02": "speed out of range",
        "03": "motor is already running at that speed",
        "04": "not compatible with the sensor",
    },
    "HS": {
        "01": "parameter error",
        "02": "already running in that mode",
        "03": "not compatible with the sensor",
    },
}


def status_meaning(command: str, status: str) -> str:
    """The human meaning of ``status`` in reply to ``command`` (e.g. ``("GD", "10")``)."""
    if status in ("00", "99") or (command == "SCIP2.0" and status == "0"):
        return "ok"
    base = command[:2]
    if base in SCAN_COMMANDS:
        if status in _SCAN_STATUS:
            return _SCAN_STATUS[status]
        if status.isdigit() and 21 <= int(status) <= 49:
            return "processing stopped to verify an error"
        if status.isdigit() and 50 <= int(status) <= 97:
            return "hardware trouble (laser, motor malfunction)"
    meaning = _COMMAND_STATUS.get(base, {}).get(status) or _COMMON_STATUS.get(status)
    return meaning or f"unknown status {status!r}"


def status_error(command: str, status: str) -> DeviceStatusError:
    """The exception for a failed command."""
    return DeviceStatusError(command, status, status_meaning(command, status))


# ---------------------------------------------------------------- host -> sensor


@dataclass(frozen=True, slots=True)
class Command:
    """A parameterless or pre-formatted command line: ``VV``, ``PP``, ``II``, ``BM``, ``QT``,
    ``RS``, ``TM0``/``TM1``/``TM2``, ``SCIP2.0``, or any other ``name`` + ``params``.
    """

    name: str
    params: str = ""
    tag: str = ""  # the optional ";string" echoed back (<= 16 chars)

    def check(self) -> None:
        if len(self.tag) > 16 or not _STRING_OK.fullmatch(self.tag.encode("ascii", "replace")):
            raise ValueError(f"invalid command string {self.tag!r}")

    def encode(self) -> bytes:
        self.check()
        tail = f";{self.tag}" if self.tag else ""
        return f"{self.name}{self.params}{tail}\n".encode("ascii")


@dataclass(frozen=True, slots=True)
class ScanCommand:
    """``GD``/``GS`` (one scan) or ``MD``/``MS`` (``count`` scans, 0 = until ``QT``).

    ``interval`` scans are skipped between two sent scans (MD/MS only).
    """

    name: str
    first_step: int = AMIN
    last_step: int = AMAX
    cluster: int = 1
    interval: int = 0
    count: int = 0
    tag: str = ""

    def check(self) -> None:
        if self.name not in SCAN_COMMANDS:
            raise ValueError(f"not a scan command: {self.name!r}")
        if not 0 <= self.first_step <= self.last_step <= MAX_STEP:
            raise ValueError(f"steps must satisfy 0 <= first <= last <= {MAX_STEP}")
        if not 0 <= self.cluster <= 99 or not 0 <= self.interval <= 9 or not 0 <= self.count <= 99:
            raise ValueError("cluster 0..99, interval 0..9, count 0..99")

    @property
    def width(self) -> int:
        """Characters per value: 3 for GD/MD, 2 for GS/MS."""
        return 3 if self.name[1] == "D" else 2

    @property
    def continuous(self) -> bool:
        return self.name[0] == "M"

    def params(self) -> str:
        p = f"{self.first_step:04d}{self.last_step:04d}{self.cluster:02d}"
        return p + (f"{self.interval:01d}{self.count:02d}" if self.continuous else "")

    def encode(self) -> bytes:
        self.check()
        tail = f";{self.tag}" if self.tag else ""
        return f"{self.name}{self.params()}{tail}\n".encode("ascii")


def value_count(first_step: int, last_step: int, cluster: int) -> int:
    """Values in a reply: the last group may be partial (682 steps at cluster 3 -> 228)."""
    c = max(cluster, 1)
    return (last_step - first_step + 1 + c - 1) // c


# ---------------------------------------------------------------- sensor -> host


@dataclass(frozen=True, slots=True)
class StatusReply:
    """A reply that carries only a status: BM, QT, RS, TM0/TM2, SS, CR, HS, the MD/MS
    acknowledgement, SCIP2.0, and every error reply.

    ``echo`` is the command line as echoed (without the ``;string``), ``tag`` the string.
    """

    echo: str
    status: str
    tag: str = ""

    @property
    def command(self) -> str:
        return "SCIP2.0" if self.echo.startswith("SCIP") else self.echo[:2]

    @property
    def ok(self) -> bool:
        return self.status in ("00", "99") or (self.command == "SCIP2.0" and self.status == "0")

    def error(self) -> DeviceStatusError:
        return status_error(self.command, self.status)


@dataclass(frozen=True, slots=True)
class VersionInfo:
    """VV reply."""

    vendor: str
    product: str
    firmware: str
    protocol: str
    serial: str

    KEYS: ClassVar[tuple[str, ...]] = ("VEND", "PROD", "FIRM", "PROT", "SERI")


@dataclass(frozen=True, slots=True)
class SensorParams:
    """PP reply. Steps per turn ``ares``; ``amin``/``amax`` detection range; ``afrt`` front."""

    model: str
    dmin_mm: int
    dmax_mm: int
    ares: int
    amin: int
    amax: int
    afrt: int
    scan_rpm: int

    KEYS: ClassVar[tuple[str, ...]] = ("MODL", "DMIN", "DMAX", "ARES", "AMIN", "AMAX", "AFRT", "SCAN")

    def check(self) -> None:
        if not (0 <= self.amin <= self.afrt <= self.amax and self.ares > 0 and self.scan_rpm > 0):
            raise ProtocolError(f"implausible sensor parameters {self}")


@dataclass(frozen=True, slots=True)
class SensorStatus:
    """II reply (values as sent; ``time_ms`` decoded from the 6 hex digits of URG-04LX)."""

    model: str
    laser: str
    scan_speed: str
    measure_mode: str
    bit_rate: str
    time_ms: int
    status: str

    KEYS: ClassVar[tuple[str, ...]] = ("MODL", "LASR", "SCSP", "MESM", "SBPS", "TIME", "STAT")


@dataclass(frozen=True, slots=True)
class TimeReply:
    """TM1 reply: the sensor's 24-bit millisecond timer."""

    timestamp_ms: int
    tag: str = ""


@dataclass(frozen=True, slots=True)
class ScanReply:
    """One decoded scan (GD/GS reply, or one MD/MS data reply).

    ``ranges_mm[i]`` covers steps ``first_step + i*cluster ..``; values < 20 are error codes.
    ``remaining`` is the MD/MS remaining-scan count (0 for GD/GS and unlimited MD/MS).
    """

    command: str
    first_step: int
    last_step: int
    cluster: int
    remaining: int
    timestamp_ms: int
    ranges_mm: npt.NDArray[np.uint32] = field(compare=False)
    tag: str = ""

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, ScanReply):
            return NotImplemented
        return (
            (self.command, self.first_step, self.last_step, self.cluster, self.remaining)
            == (other.command, other.first_step, other.last_step, other.cluster, other.remaining)
            and self.timestamp_ms == other.timestamp_ms
            and self.tag == other.tag
            and np.array_equal(self.ranges_mm, other.ranges_mm)
        )

    __hash__ = None  # type: ignore[assignment]


@dataclass(frozen=True, slots=True)
class LaserScanMsg:
    """A scan as the driver delivers it.

    Attributes:
        host_stamp_ns: host clock time of step 0 of the scan (the device timer mapped to
            the driver's clock, wrap-corrected).
        device_stamp_ms: the raw 24-bit device timer at step 0.
        first_step, last_step, cluster: the requested window.
        ranges_mm: one value per cluster; values < 20 are error codes (see
            ``RANGE_ERROR_MEANINGS``).
    """

    host_stamp_ns: int
    device_stamp_ms: int
    first_step: int
    last_step: int
    cluster: int
    ranges_mm: npt.NDArray[np.uint32] = field(compare=False)


ScipReply = StatusReply | VersionInfo | SensorParams | SensorStatus | TimeReply | ScanReply
