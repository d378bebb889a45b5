"""Reader for BreezySLAM / CoreSLAM ``.dat`` logs (the Mines ParisTech URG-04LX logs).

One scan per line, 707 whitespace-separated tokens: 0 timestamp (microseconds), 1 unused,
2 and 3 the cumulative left and right encoder counts, 4..23 unused, 24..705 the 682 URG
ranges in mm (steps 44..725, right to left), 706 an unused trailing value. The reader
streams line by line (constant memory) and names the file and line of any malformed one.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from mapping.errors import LogFormatError
from mapping.logs.events import EncoderEvent, LogEvent, urg_range_scan
from mapping.types import EncoderSample

TOKENS_PER_LINE = 707
RANGES_FIRST_TOKEN = 24
RANGE_COUNT = 682
#: URG step of the first range (the 682 readings are steps 44..725, cluster 1).
FIRST_STEP = 44
#: Longest accepted line; a real line is about 2.3 kB.
MAX_LINE_BYTES = 16_384
#: Largest value the URG's 3-character (18-bit) encoding can carry; above is corruption.
MAX_RANGE_MM = 262_143


@dataclass(frozen=True, slots=True)
class BreezyRecord:
    """One line of a ``.dat`` log: stamp, cumulative encoder counts, 682 ranges in mm."""

    stamp_ns: int
    left_count: int
    right_count: int
    ranges_mm: npt.NDArray[np.uint32]


def _parse_line(line: bytes, where: str) -> BreezyRecord:
    if len(line) > MAX_LINE_BYTES:
        raise LogFormatError(f"{where}: line longer than {MAX_LINE_BYTES} bytes")
    tokens = line.split()
    if len(tokens) != TOKENS_PER_LINE:
        raise LogFormatError(f"{where}: expected {TOKENS_PER_LINE} tokens, got {len(tokens)}")
    try:
        stamp_us = int(tokens[0])
        left = int(tokens[2])
        right = int(tokens[3])
        # numpy parses the byte strings itself (3x faster than int() per token).
        ranges = np.array(tokens[RANGES_FIRST_TOKEN : RANGES_FIRST_TOKEN + RANGE_COUNT], dtype=np.int64)
    except ValueError as exc:
        raise LogFormatError(f"{where}: a timestamp, count or range is not an integer ({exc})") from exc
    if ranges.min() < 0 or ranges.max() > MAX_RANGE_MM:
        raise LogFormatError(f"{where}: range outside 0..{MAX_RANGE_MM} mm")
    return BreezyRecord(stamp_us * 1000, left, right, ranges.astype(np.uint32))


def read_breezyslam(path: str | Path) -> Iterator[BreezyRecord]:
    """Stream the records of a ``.dat`` log in file order.

    Raises:
        LogFormatError: a line is malformed, or the timestamps go backwards; the message
            names the file and the 1-based line number. Records before it were yielded.
        OSError: the file cannot be opened.
    """
    path = Path(path)
    last_stamp = None
    with path.open("rb") as f:
        for lineno, line in enumerate(f, start=1):
            if not line.strip():
                continue
            record = _parse_line(line, f"{path}:{lineno}")
            if last_stamp is not None and record.stamp_ns < last_stamp:
                raise LogFormatError(f"{path}:{lineno}: timestamp goes backwards")
            last_stamp = record.stamp_ns
            yield record


def read_events(path: str | Path) -> Iterator[LogEvent]:
    """Stream a ``.dat`` log as typed events: per line an encoder event, then the scan."""
    for record in read_breezyslam(path):
        yield EncoderEvent(EncoderSample(record.stamp_ns, record.left_count, record.right_count))
        yield urg_range_scan(record.ranges_mm, FIRST_STEP, 1, record.stamp_ns)


def looks_like_breezyslam(head: bytes) -> bool:
    """True when the first line of ``head`` has the token count of a ``.dat`` line."""
    first = head.split(b"\n", 1)[0]
    tokens = first.split()
    return len(tokens) == TOKENS_PER_LINE and tokens[0].isdigit()


def count_scans(path: str | Path) -> int:
    """Number of non-empty lines (= scans), read in blocks with constant memory."""
    count = 0
    with Path(path).open("rb") as f:
        for line in f:
            if line.strip():
                count += 1
    return count
