"""A byte-level URG-04LX emulator (sans-I/O): SCIP 2.0 command lines in, replies out.

Host it with :mod:`drivers.io.emulator_host`. It answers VV, PP, II, BM, QT, RS, TM0/1/2, SS,
CR, HS, GD/GS, MD/MS, SCIP2.0; a bare line terminator is ignored; anything else gets the
undefined-command status ``0E``. It reports firmware 3.2.00, which has HS but not the DB
malfunction simulation (3.3.00+), so DB is undefined as on such a unit. With
``boot_scip1=True`` it powers up in SCIP 1.1 as classic URG-04LX firmware does: every
command but ``SCIP2.0`` then answers status ``E``.

Choices where the spec is silent (protocols.md section 8): ``SCIP2.0`` when already in
SCIP 2.0 answers ``0`` (a no-op success); a final partial cluster is sent (682 steps at
cluster 3 -> 228 values); in a cluster the minimum excluding error codes is sent, or the
smallest error code if all are errors; GS/MS values above 4095 mm are sent as error code
0 (no echo) rather than a false obstacle at 4.095 m; ``CR`` is recorded but the scan
period stays 100 ms; MD/MS scans start on 100 ms motor revolutions.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from drivers.laser.codec import encode_info, encode_scan, encode_status, encode_time
from drivers.laser.messages import (
    AFRT,
    AMAX,
    AMIN,
    ARES,
    MAX_STEP,
    MIN_VALID_MM,
    VALID_BAUDS,
    value_count,
)
from drivers.laser.scenes import STEPS, ScanSource

SCAN_PERIOD_NS = 100_000_000
MAX_COMMAND_BYTES = 64
#: At most this many overdue MD scans are sent at once when the host ticked late.
MAX_CATCH_UP = 5
_STRING_CHARS = frozenset(b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789 ._+@")


def cluster_values(
    ranges: npt.NDArray[np.uint32], first: int, last: int, cluster: int
) -> npt.NDArray[np.uint32]:
    """Merge ``cluster`` adjacent steps: the minimum excluding error codes (< 20)."""
    c = max(cluster, 1)
    window = ranges[first : last + 1].astype(np.int64)
    n = value_count(first, last, cluster)
    padded = np.full(n * c, -1, dtype=np.int64)
    padded[: window.size] = window
    groups = padded.reshape(n, c)
    big = 1 << 40
    valid = np.where(groups >= MIN_VALID_MM, groups, big).min(axis=1)
    codes = np.where((groups >= 0) & (groups < MIN_VALID_MM), groups, big).min(axis=1)
    out: npt.NDArray[np.uint32] = np.where(valid < big, valid, codes).astype(np.uint32)
    return out


class LaserEmulator:
    """The emulated sensor. ``clock`` returns ns; the 24-bit ms timer runs from power-up.

    Args:
        source: the range data.
        clock: ns clock (also passed to ``poll`` by the host; they must agree).
        boot_scip1: power up in SCIP 1.1 (needs ``SCIP2.0`` first).
        timer_start_ms: timer value at power-up (lets tests cross the 24-bit wrap soon).
        serial: the SERI field of VV.
    """

    def __init__(
        self,
        source: ScanSource,
        clock: Callable[[], int] = time.monotonic_ns,
        boot_scip1: bool = False,
        timer_start_ms: int = 0,
        serial: str = "H0000001",
    ) -> None:
        self.source = source
        self._clock = clock
        self.boot_scip1 = boot_scip1
        self.timer_start_ms = timer_start_ms
        self.serial = serial
        self.commands_seen: deque[str] = deque(maxlen=256)
        self.scans_sent = 0
        self.reset()

    def reset(self) -> None:
        """Power cycle: laser off, default bit rate and speed, timer restarts."""
        self.scip2 = not self.boot_scip1
        self._inbuf = bytearray()
        self._power_ns = self._clock()
        self.laser_on = False
        self.time_adjust = False
        self.baud = 19200
        self.motor_level = 0
        self.high_sensitivity = False
        self._md: tuple[bytes, str, int, int, int, int, int, str] | None = None
        self._md_next_ns = 0
        self._md_remaining = 0
        self._md_skip = 0

    @property
    def pending_input_bytes(self) -> int:
        """Bytes of an unterminated command line held (at most ``MAX_COMMAND_BYTES``)."""
        return len(self._inbuf)

    # ------------------------------------------------------------------ timer

    def timer_ms(self, now_ns: int | None = None) -> int:
        now = self._clock() if now_ns is None else now_ns
        return (self.timer_start_ms + (now - self._power_ns) // 1_000_000) & 0xFFFFFF

    # ------------------------------------------------------------------ input

    def receive(self, data: bytes) -> bytes:
        out = bytearray()
        self._inbuf += data
        while True:
            cut = min((i for i in (self._inbuf.find(b"\n"), self._inbuf.find(b"\r")) if i >= 0), default=-1)
            if cut < 0:
                if len(self._inbuf) > MAX_COMMAND_BYTES:
                    # No terminator in sight: a real sensor would overflow; keep only the tail.
                    del self._inbuf[:-MAX_COMMAND_BYTES]
                break
            line = bytes(self._inbuf[:cut])
            del self._inbuf[: cut + 1]
            if line:
                out += self._command(line)
        return bytes(out)

    def _command(self, line: bytes) -> bytes:
        text = line.decode("ascii", "replace")
        self.commands_seen.append(text)
        if text.startswith("SCIP2.0"):
            self.scip2 = True
            return encode_status(line, "0")
        if not self.scip2:
            return encode_status(line, "E")
        body, sep, tag = line.partition(b";")
        if sep and len(tag) > 16:
            return encode_status(line, "0G")
        if sep and not set(tag) <= _STRING_CHARS:
            return encode_status(line, "0H")
        name, params = body[:2].decode("ascii", "replace"), body[2:].decode("ascii", "replace")
        if self.time_adjust and name != "TM":
            return encode_status(line, "0E")
        handler = _HANDLERS.get(name)
        if handler is None or len(body) > 20:
            return encode_status(line, "0E")
        method: Callable[[bytes, str, str], bytes] = getattr(self, handler)
        return method(line, params, tag.decode("ascii", "replace"))

    # ------------------------------------------------------------------ commands

    def _vv(self, line: bytes, params: str, tag: str) -> bytes:
        if params:
            return encode_status(line, "0E")
        return encode_info(
            line,
            [
                ("VEND", "Hokuyo Automatic Co.,Ltd."),
                ("PROD", "SOKUIKI Sensor URG-04LX"),
                ("FIRM", "3.2.00(amr-console emulator)"),
                ("PROT", "SCIP 2.0"),
                ("SERI", self.serial),
            ],
        )

    def _pp(self, line: bytes, params: str, tag: str) -> bytes:
        if params:
            return encode_status(line, "0E")
        return encode_info(
            line,
            [
                ("MODL", "URG-04LX(Hokuyo Automatic Co.,Ltd.)"),
                ("DMIN", "20"),
                ("DMAX", "5600"),
                ("ARES", str(ARES)),
                ("AMIN", str(AMIN)),
                ("AMAX", str(AMAX)),
                ("AFRT", str(AFRT)),
                ("SCAN", "600"),
            ],
        )

    def _ii(self, line: bytes, params: str, tag: str) -> bytes:
        if params:
            return encode_status(line, "0E")
        speed = "Initial(600[rpm])" if self.motor_level == 0 else f"Level {self.motor_level:02d}"
        mode = "Measuring by Continuous Mode" if self._md is not None else "IDLE"
        return encode_info(
            line,
            [
                ("MODL", "URG-04LX(Hokuyo Automatic Co.,Ltd.)"),
                ("LASR", "ON" if self.laser_on else "OFF"),
                ("SCSP", speed),
                ("MESM", mode),
                ("SBPS", f"{self.baud}[bps]"),
                ("TIME", f"{self.timer_ms():06X}"),
                ("STAT", "Sensor works well."),
            ],
        )

    def _bm(self, line: bytes, params: str, tag: str) -> bytes:
        if params:
            return encode_status(line, "0E")
        if self.laser_on:
            return encode_status(line, "02")
        self.laser_on = True
        return encode_status(line, "00")

    def _qt(self, line: bytes, params: str, tag: str) -> bytes:
        self.laser_on = False
        self._md = None
        return encode_status(line, "00")

    def _rs(self, line: bytes, params: str, tag: str) -> bytes:
        scip2, pending = self.scip2, self._inbuf
        self.reset()
        # RS is not a power cycle: the protocol and commands already queued behind it stay.
        self.scip2, self._inbuf = scip2, pending
        return encode_status(line, "00")

    def _tm(self, line: bytes, params: str, tag: str) -> bytes:
        if params == "0":
            if self.time_adjust:
                return encode_status(line, "02")
            self.time_adjust, self.laser_on, self._md = True, False, None
            return encode_status(line, "00")
        if params == "1":
            if not self.time_adjust:
                return encode_status(line, "04")
            return encode_time(line, self.timer_ms())
        if params == "2":
            if not self.time_adjust:
                return encode_status(line, "03")
            self.time_adjust = False
            return encode_status(line, "00")
        return encode_status(line, "01")

    def _ss(self, line: bytes, params: str, tag: str) -> bytes:
        if len(params) != 6 or not params.isdigit():
            return encode_status(line, "01")
        baud = int(params)
        if baud not in VALID_BAUDS:
            return encode_status(line, "02")
        if baud == 38400:
            return encode_status(line, "04")  # listed by SCIP 2.0, not supported by URG-04LX
        if baud == self.baud:
            return encode_status(line, "03")
        self.baud = baud
        return encode_status(line, "00")

    def _cr(self, line: bytes, params: str, tag: str) -> bytes:
        if len(params) != 2 or not params.isdigit():
            return encode_status(line, "01")
        level = int(params)
        if level == 99:
            level = 0
        elif level > 10:
            return encode_status(line, "02")
        if level == self.motor_level:
            return encode_status(line, "03")
        self.motor_level = level
        return encode_status(line, "00")

    def _hs(self, line: bytes, params: str, tag: str) -> bytes:
        if params not in ("0", "1"):
            return encode_status(line, "01")
        high = params == "1"
        if high == self.high_sensitivity:
            return encode_status(line, "02")
        self.high_sensitivity = high
        return encode_status(line, "00")

    def _scan_params(self, name: str, params: str) -> tuple[str, tuple[int, ...]]:
        need = 10 if name[0] == "G" else 13
        if len(params) < need:
            return "0C", ()
        if len(params) > need:
            return "0F", ()
        fields = [(params[0:4], "01"), (params[4:8], "02"), (params[8:10], "03")]
        if name[0] == "M":
            fields += [(params[10:11], "06"), (params[11:13], "07")]
        for text, code in fields:
            if not text.isdigit():
                return code, ()
        first, last, cluster = int(params[0:4]), int(params[4:8]), int(params[8:10])
        if last > MAX_STEP or first > MAX_STEP:
            return "04", ()
        if last < first:
            return "05", ()
        if name[0] == "M":
            return "00", (first, last, cluster, int(params[10:11]), int(params[11:13]))
        return "00", (first, last, cluster)

    def _values(self, name: str, first: int, last: int, cluster: int, now_ns: int) -> npt.NDArray[np.uint32]:
        ranges = np.asarray(self.source.ranges_mm(now_ns), dtype=np.uint32)
        if ranges.shape != (STEPS,):
            raise ValueError(f"ScanSource returned shape {ranges.shape}, expected ({STEPS},)")
        values = cluster_values(ranges, first, last, cluster)
        if name[1] == "S":
            values = np.where(values > 4095, 0, values).astype(np.uint32)
        else:
            values = np.minimum(values, (1 << 18) - 1).astype(np.uint32)  # a source bug must not crash us
        return values

    def _gd(self, line: bytes, params: str, tag: str) -> bytes:
        name = line[:2].decode()
        status, p = self._scan_params(name, params)
        if status != "00":
            return encode_status(line, status)
        if not self.laser_on:
            return encode_status(line, "10")
        now = self._clock()
        self.scans_sent += 1
        values = self._values(name, p[0], p[1], p[2], now)
        return encode_scan(line, "00", self.timer_ms(now), values, 3 if name[1] == "D" else 2)

    def _md_start(self, line: bytes, params: str, tag: str) -> bytes:
        name = line[:2].decode()
        status, p = self._scan_params(name, params)
        if status != "00":
            return encode_status(line, status)
        first, last, cluster, interval, count = p
        self.laser_on = True
        self._md = (line, name, first, last, cluster, interval, count, tag)
        self._md_remaining = count
        self._md_skip = 0
        now = self._clock()
        # Scans start on whole motor revolutions since power-up.
        elapsed = now - self._power_ns
        self._md_next_ns = self._power_ns + (elapsed // SCAN_PERIOD_NS + 1) * SCAN_PERIOD_NS
        return encode_status(line, "00")

    # ------------------------------------------------------------------ spontaneous output

    def next_deadline_ns(self) -> int | None:
        return self._md_next_ns if self._md is not None else None

    def poll(self, now_ns: int) -> bytes:
        if self._md is None or now_ns < self._md_next_ns:
            return b""
        out = bytearray()
        late = 0
        while self._md is not None and now_ns >= self._md_next_ns:
            at = self._md_next_ns
            self._md_next_ns += SCAN_PERIOD_NS
            late += 1
            if late > MAX_CATCH_UP:
                continue  # the host fell far behind; a real sensor's data would be lost too
            out += self._md_scan(at)
        return bytes(out)

    def _md_scan(self, at_ns: int) -> bytes:
        assert self._md is not None
        _line, name, first, last, cluster, interval, count, tag = self._md
        if self._md_skip > 0:
            self._md_skip -= 1
            return b""
        self._md_skip = interval
        if count:
            self._md_remaining -= 1
        remaining = max(self._md_remaining, 0)
        echo = f"{name}{first:04d}{last:04d}{cluster:02d}{interval:01d}{remaining:02d}"
        if tag:
            echo += f";{tag}"
        values = self._values(name, first, last, cluster, at_ns)
        self.scans_sent += 1
        data = encode_scan(
            echo.encode("ascii"), "99", self.timer_ms(at_ns), values, 3 if name[1] == "D" else 2
        )
        if count and self._md_remaining <= 0:
            self._md = None
            self.laser_on = False
        return data


# Method names rather than functions, so a subclass can override one command (fault tests).
_HANDLERS = {
    "VV": "_vv",
    "PP": "_pp",
    "II": "_ii",
    "BM": "_bm",
    "QT": "_qt",
    "RS": "_rs",
    "TM": "_tm",
    "SS": "_ss",
    "CR": "_cr",
    "HS": "_hs",
    "GD": "_gd",
    "GS": "_gd",
    "MD": "_md_start",
    "MS": "_md_start",
}

__all__ = ["MAX_COMMAND_BYTES", "SCAN_PERIOD_NS", "LaserEmulator", "ScanSource", "cluster_values"]
