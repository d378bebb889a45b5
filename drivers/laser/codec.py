"""Sans-I/O SCIP 2.0 codec for the URG-04LX: sensor reply stream -> typed replies, and back.

:class:`ScipParser` turns the byte stream from the sensor into :mod:`drivers.laser.messages`
replies. A reply is the echo line, a status line, payload lines, and an empty line; the
parser cuts the stream at the empty line, so it resynchronises after any garbage at the
next reply boundary. Malformed replies are dropped and counted (``checksum_errors`` for a
wrong SUM, ``resyncs`` for anything else) and never raise. Limits: ``max_reply_bytes``
bounds the buffered bytes of one reply, ``max_line_bytes`` each line.

The ``encode_*`` functions build sensor replies byte for byte (used by the emulator and
by golden tests).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from drivers.errors import ProtocolError
from drivers.laser.messages import (
    SCAN_COMMANDS,
    ScanReply,
    ScipReply,
    SensorParams,
    SensorStatus,
    StatusReply,
    TimeReply,
    VersionInfo,
    value_count,
)
from drivers.laser.scip_encoding import (
    BlockError,
    checksum,
    decode_int,
    encode_int,
    encode_values,
    frame_block,
    with_sum,
)

#: A full 769-step 3-char reply is ~2.4 kB; anything far beyond is garbage.
DEFAULT_MAX_REPLY = 8192
DEFAULT_MAX_LINE = 128


def _split_tag(echo: bytes) -> tuple[str, str]:
    text = echo.decode("ascii", "replace")
    head, _, tag = text.partition(";")
    return head, tag


def _status_of(line: bytes) -> str:
    """The status text of a status line; checks its SUM (SCIP 1.1 style 1-char has none)."""
    if len(line) == 1:
        return line.decode("ascii", "replace")
    if len(line) != 3:
        raise ProtocolError(f"bad status line {line!r}")
    if checksum(line[:2]) != line[2]:
        raise BlockError(f"status line SUM mismatch in {line!r}", checksum=True)
    return line[:2].decode("ascii", "replace")


def _info_fields(lines: list[bytes]) -> dict[str, str]:
    fields: dict[str, str] = {}
    for line in lines:
        # The SUM itself may be ';' (0x3B), so split by position, not by searching.
        if len(line) < 3 or line[-2] != 0x3B:
            raise ProtocolError(f"info line without ';SUM': {line!r}")
        body = line[:-2]
        if checksum(body) != line[-1]:
            raise BlockError(f"info line SUM mismatch in {line!r}", checksum=True)
        key, sep, value = body.partition(b":")
        if not sep:
            raise ProtocolError(f"info line without ':' {line!r}")
        fields[key.decode("ascii", "replace")] = value.decode("ascii", "replace")
    return fields


def _require(fields: dict[str, str], keys: tuple[str, ...], what: str) -> list[str]:
    missing = [k for k in keys if k not in fields]
    if missing:
        raise ProtocolError(f"{what} reply lacks {missing}")
    return [fields[k] for k in keys]


def _int_field(value: str, key: str) -> int:
    try:
        return int(value)
    except ValueError as exc:
        raise ProtocolError(f"{key} is not an integer: {value!r}") from exc


def parse_info(command: str, lines: list[bytes]) -> VersionInfo | SensorParams | SensorStatus:
    """Decode the payload lines of a VV, PP or II reply.

    Raises:
        ProtocolError: missing key, bad SUM (``BlockError``) or a non-numeric number.
    """
    fields = _info_fields(lines)
    if command == "VV":
        return VersionInfo(*_require(fields, VersionInfo.KEYS, "VV"))
    if command == "PP":
        model, *numbers = _require(fields, SensorParams.KEYS, "PP")
        ints = [_int_field(v, k) for v, k in zip(numbers, SensorParams.KEYS[1:], strict=True)]
        params = SensorParams(model, *ints)
        params.check()
        return params
    values = _require(fields, SensorStatus.KEYS, "II")
    time_text = values[5]
    try:
        time_ms = int(time_text, 16)
    except ValueError as exc:
        raise ProtocolError(f"II TIME is not hex: {time_text!r}") from exc
    return SensorStatus(values[0], values[1], values[2], values[3], values[4], time_ms, values[6])


def _scan_window(command: str, head: str) -> tuple[int, int, int, int]:
    digits = head[2:]
    expected = 10 if command[0] == "G" else 13
    if len(digits) != expected or not digits.isdigit():
        raise ProtocolError(f"bad {command} echo {head!r}")
    first, last, cluster = int(digits[0:4]), int(digits[4:8]), int(digits[8:10])
    remaining = int(digits[11:13]) if command[0] == "M" else 0
    if first > last:
        raise ProtocolError(f"{command} echo has first step > last step: {head!r}")
    return first, last, cluster, remaining


def parse_reply(block: bytes, max_line_bytes: int = DEFAULT_MAX_LINE) -> ScipReply:
    """Decode one reply: the bytes up to and including the LF before the empty line.

    Data lines are limited to 64 characters, other lines to ``max_line_bytes``.

    Raises:
        ProtocolError: malformed reply; ``BlockError`` with ``checksum=True`` for a bad SUM.
    """
    if not block.endswith(b"\n"):
        block += b"\n"
    # Only the first three lines are cut apart here: a scan's data lines are checked and
    # decoded in one pass by the kernel.
    parts = block.split(b"\n", 3)
    if len(parts) < 3:
        raise ProtocolError("reply has no status line")
    echo, status_line = parts[0], parts[1]
    if len(echo) > max_line_bytes:
        raise ProtocolError(f"echo line longer than {max_line_bytes} bytes")
    head, tag = _split_tag(echo)
    status = _status_of(status_line)
    command = "SCIP2.0" if head.startswith("SCIP") else head[:2]
    has_payload = len(parts) == 4
    if command in SCAN_COMMANDS and status in ("00", "99") and has_payload:
        return _parse_scan(command, head, tag, status, parts[2], parts[3])
    lines = block[:-1].split(b"\n")
    if status != "00" or command not in ("VV", "PP", "II", "TM"):
        if has_payload:
            raise ProtocolError(f"unexpected payload after {command} status {status!r}")
        return StatusReply(head, status, tag)
    if command == "TM":
        if head == "TM1":
            if len(lines) != 3 or len(lines[2]) != 5 or checksum(lines[2][:4]) != lines[2][4]:
                raise BlockError("bad TM1 time line", checksum=len(lines) == 3 and len(lines[2]) == 5)
            return TimeReply(decode_int(lines[2][:4]), tag)
        if has_payload:
            raise ProtocolError(f"unexpected payload after {head}")
        return StatusReply(head, status, tag)
    if any(len(line) > max_line_bytes for line in lines[2:]):
        raise ProtocolError(f"info line longer than {max_line_bytes} bytes")
    return parse_info(command, lines[2:])


def _parse_scan(command: str, head: str, tag: str, status: str, ts_line: bytes, data: bytes) -> ScanReply:
    if (command[0] == "G" and status != "00") or (command[0] == "M" and status != "99"):
        raise ProtocolError(f"{command} data with status {status!r}")
    first, last, cluster, remaining = _scan_window(command, head)
    if len(ts_line) != 5:
        raise ProtocolError(f"bad timestamp line {ts_line!r}")
    if checksum(ts_line[:4]) != ts_line[4]:
        raise BlockError("timestamp line SUM mismatch", checksum=True)
    timestamp_ms = decode_int(ts_line[:4])
    # Imported here so that emulators, which only encode, never pay for importing numba.
    from drivers.laser.scip_kernel import decode_block

    ranges = decode_block(data, 3 if command[1] == "D" else 2)
    expected = value_count(first, last, cluster)
    if ranges.size != expected:
        raise ProtocolError(f"{command} carried {ranges.size} values, expected {expected}")
    return ScanReply(command, first, last, cluster, remaining, timestamp_ms, ranges, tag)


class ScipParser:
    """Incremental parser of the sensor -> host byte stream.

    Call :meth:`feed` with whatever bytes arrived; it returns every complete reply.
    Garbage never raises: it is dropped, counted, and parsing resumes at the next reply.

    Args:
        max_reply_bytes: a reply that grows beyond this without its terminating empty
            line is dropped (counted in ``oversize``).
        max_line_bytes: a reply with a longer line is dropped.
    """

    def __init__(self, max_reply_bytes: int = DEFAULT_MAX_REPLY, max_line_bytes: int = DEFAULT_MAX_LINE):
        self.max_reply_bytes = max_reply_bytes
        self.max_line_bytes = max_line_bytes
        self._buf = bytearray()
        self._search_from = 0
        self._discarding = False
        self.checksum_errors = 0
        self.resyncs = 0
        self.oversize = 0
        self.last_error: str | None = None

    @property
    def buffered(self) -> int:
        """Bytes held waiting for the end of a reply (always <= max_reply_bytes)."""
        return len(self._buf)

    def reset(self) -> None:
        """Drop any partial reply (after a reconnect)."""
        self._buf.clear()
        self._search_from = 0
        self._discarding = False

    def feed(self, data: bytes) -> list[ScipReply]:
        """Consume bytes; return the replies completed by them, in order."""
        out: list[ScipReply] = []
        buf = self._buf
        buf += data
        pos = 0  # consumed prefix of buf; removed once at the end
        while True:
            if self._discarding:
                # Inside an over-long reply: skip to its end (an empty line).
                end = buf.find(b"\n\n", pos)
                if end < 0:
                    pos = len(buf) - (1 if buf.endswith(b"\n") else 0)
                    self._search_from = 0
                    break
                pos = end + 2
                self._discarding = False
                self._search_from = 0
            # Stray LFs between replies carry nothing.
            n = len(buf)
            while pos < n and buf[pos] == 0x0A:
                pos += 1
            end = buf.find(b"\n\n", max(pos, self._search_from - 1))
            if end < 0:
                self._search_from = n
                if n - pos > self.max_reply_bytes:
                    pos = n
                    self._drop_oversize()
                    continue
                break
            block = bytes(buf[pos : end + 1])
            pos = end + 2
            self._search_from = 0
            if len(block) > self.max_reply_bytes:
                self.oversize += 1
                self.resyncs += 1
                self.last_error = f"reply longer than {self.max_reply_bytes} bytes dropped"
                continue
            reply = self._parse(block)
            if reply is not None:
                out.append(reply)
        if pos:
            del buf[:pos]
            self._search_from = max(self._search_from - pos, 0)
        return out

    def _drop_oversize(self) -> None:
        self.oversize += 1
        self.resyncs += 1
        self.last_error = f"no reply end within {self.max_reply_bytes} bytes; skipping to the next"
        self._search_from = 0
        self._discarding = True

    def _parse(self, block: bytes) -> ScipReply | None:
        try:
            return parse_reply(block, self.max_line_bytes)
        except BlockError as exc:
            if exc.checksum:
                self.checksum_errors += 1
            else:
                self.resyncs += 1
            self.last_error = str(exc)
        except ProtocolError as exc:
            self.resyncs += 1
            self.last_error = str(exc)
        return None


# ---------------------------------------------------------------- sensor-side encoders


def encode_status(echo: bytes, status: str) -> bytes:
    """``echo LF status SUM LF LF`` (SCIP 1.1-style 1-char status has no SUM)."""
    s = status.encode("ascii")
    line = s if len(s) == 1 else with_sum(s)
    return echo + b"\n" + line + b"\n\n"


def encode_info(echo: bytes, fields: list[tuple[str, str]]) -> bytes:
    """A VV/PP/II reply: ``KEY:VALUE;SUM`` lines, SUM over the bytes before ``;``."""
    out = bytearray(echo + b"\n" + with_sum(b"00") + b"\n")
    for key, value in fields:
        body = f"{key}:{value}".encode("ascii")
        out += body + b";" + bytes((checksum(body),)) + b"\n"
    out += b"\n"
    return bytes(out)


def encode_time(echo: bytes, timestamp_ms: int) -> bytes:
    """A TM1 reply."""
    return echo + b"\n" + with_sum(b"00") + b"\n" + with_sum(encode_int(timestamp_ms, 4)) + b"\n\n"


def encode_scan(echo: bytes, status: str, timestamp_ms: int, values: npt.ArrayLike, width: int) -> bytes:
    """A GD/GS (status ``00``) or MD/MS data (status ``99``) reply carrying ``values``."""
    chars = encode_values(np.asarray(values), width)
    ts = with_sum(encode_int(timestamp_ms & 0xFFFFFF, 4))
    return echo + b"\n" + with_sum(status.encode("ascii")) + b"\n" + ts + b"\n" + frame_block(chars) + b"\n"
