"""Reader for CARMEN ``.clf`` logs: FLASER, ROBOTLASER1 and ODOM messages.

Text, one message per line, ``#`` comments; other message types (PARAM, SYNC, RAWLASER,
TRUEPOS, ...) are skipped. Line formats (ranges in metres, angles in radians, times in s):

    FLASER n r_1..r_n x y theta odom_x odom_y odom_theta ipc_timestamp ipc_hostname logger_timestamp
    ROBOTLASER1 laser_type start_angle fov angular_res max_range accuracy remission_mode
        n r_1..r_n m rem_1..rem_m laser_x laser_y laser_theta robot_x robot_y robot_theta
        tv rv forward_safety_dist side_safety_dist turn_axis ipc_timestamp ipc_hostname logger_timestamp
    ODOM x y theta tv rv accel ipc_timestamp ipc_hostname logger_timestamp

FLASER carries no angles: its n beams span 180 deg from -90 deg (right) to +90 deg,
spread evenly (the convention the Freiburg ``.sort.bag`` converter uses too). The start
angle and the step are taken at float32 precision, as a ``sensor_msgs/LaserScan`` stores
them, so a ``.clf`` and the bag converted from it give bit-identical beams (and the same
trajectory): the difference is below 1e-7 rad, far under any laser's accuracy. Every event
is stamped with the ``ipc_timestamp``, which the Freiburg relations files refer to. FLASER
and ROBOTLASER1 also yield the robot's odometry pose they carry, just before the scan.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from mapping.errors import LogFormatError
from mapping.logs.events import LogEvent, OdometryEvent, ScanEvent, seconds_text_to_ns
from mapping.types import OdometryPoseSample, Pose2D, RangeScan

MAX_LINE_BYTES = 1 << 20
_MESSAGE_NAME = re.compile(r"[A-Z][A-Z0-9_]*")
MAX_READINGS = 8192
#: CARMEN logs mark "no return" with the laser's maximum reading (80 m or more on SICKs).
DEFAULT_MAX_RANGE_M = 80.0
KEYWORDS = (b"FLASER", b"ROBOTLASER1", b"ODOM", b"RLASER", b"PARAM", b"SYNC", b"TRUEPOS", b"RAWLASER")


def _floats(tokens: list[str], where: str, what: str) -> list[float]:
    try:
        values = [float(t) for t in tokens]
    except ValueError as exc:
        raise LogFormatError(f"{where}: {what} holds a non-number ({exc})") from exc
    if not all(math.isfinite(v) for v in values):
        raise LogFormatError(f"{where}: {what} holds a non-finite number")
    return values


def _count(token: str, where: str) -> int:
    try:
        n = int(token)
    except ValueError as exc:
        raise LogFormatError(f"{where}: reading count {token!r} is not an integer") from exc
    if not 0 < n <= MAX_READINGS:
        raise LogFormatError(f"{where}: reading count {n} outside 1..{MAX_READINGS}")
    return n


def _stamp(token: str, where: str) -> int:
    try:
        return seconds_text_to_ns(token)
    except ValueError as exc:
        raise LogFormatError(f"{where}: bad ipc_timestamp {token!r}") from exc


def _scan(
    ranges: list[float], angle_min: float, angle_step: float, max_range_m: float, stamp_ns: int
) -> ScanEvent:
    r = np.asarray(ranges, dtype=np.float64)
    angles = angle_min + angle_step * np.arange(len(r), dtype=np.float64)
    valid = (r > 0.0) & (r < max_range_m)
    return ScanEvent(RangeScan(stamp_ns, angles, np.where(valid, r, 0.0), valid, max_range_m))


def _flaser(tok: list[str], where: str, max_range_m: float) -> list[LogEvent]:
    n = _count(tok[1], where)
    if len(tok) != 2 + n + 9:
        raise LogFormatError(f"{where}: FLASER with {n} readings needs {n + 11} fields, got {len(tok)}")
    ranges = _floats(tok[2 : 2 + n], where, "the ranges")
    _, _, _, ox, oy, oth = _floats(tok[2 + n : 2 + n + 6], where, "the poses")
    stamp = _stamp(tok[2 + n + 6], where)
    step = float(np.float32(math.pi / (n - 1))) if n > 1 else 0.0
    return [
        OdometryEvent(OdometryPoseSample(stamp, Pose2D(ox, oy, oth))),
        _scan(ranges, float(np.float32(-0.5 * math.pi)), step, max_range_m, stamp),
    ]


def _robotlaser(tok: list[str], where: str, max_range_m: float) -> list[LogEvent]:
    if len(tok) < 10:
        raise LogFormatError(f"{where}: ROBOTLASER1 is too short ({len(tok)} fields)")
    start_angle, _fov, resolution, max_range = _floats(tok[2:6], where, "the laser geometry")
    n = _count(tok[8], where)
    m_index = 9 + n
    if len(tok) <= m_index:
        raise LogFormatError(f"{where}: ROBOTLASER1 ends inside its {n} readings")
    try:
        m = int(tok[m_index])
    except ValueError as exc:
        raise LogFormatError(f"{where}: remission count {tok[m_index]!r} is not an integer") from exc
    if not 0 <= m <= MAX_READINGS:
        raise LogFormatError(f"{where}: remission count {m} outside 0..{MAX_READINGS}")
    tail = m_index + 1 + m
    if len(tok) != tail + 14:
        raise LogFormatError(f"{where}: ROBOTLASER1 needs {tail + 14} fields, got {len(tok)}")
    ranges = _floats(tok[9 : 9 + n], where, "the ranges")
    _, _, _, rx, ry, rth = _floats(tok[tail : tail + 6], where, "the poses")
    stamp = _stamp(tok[tail + 11], where)
    limit = min(max_range_m, max_range) if max_range > 0 else max_range_m
    return [
        OdometryEvent(OdometryPoseSample(stamp, Pose2D(rx, ry, rth))),
        _scan(ranges, start_angle, resolution, limit, stamp),
    ]


def _odom(tok: list[str], where: str) -> list[LogEvent]:
    if len(tok) != 10:
        raise LogFormatError(f"{where}: ODOM needs 10 fields, got {len(tok)}")
    x, y, th = _floats(tok[1:4], where, "the pose")
    return [OdometryEvent(OdometryPoseSample(_stamp(tok[7], where), Pose2D(x, y, th)))]


def read_events(path: str | Path, max_range_m: float = DEFAULT_MAX_RANGE_M) -> Iterator[LogEvent]:
    """Stream a ``.clf`` log as typed events in file order (constant memory).

    Raises:
        LogFormatError: a FLASER/ROBOTLASER1/ODOM line is malformed (names file and line).
        OSError: the file cannot be opened.
    """
    path = Path(path)
    with path.open("rb") as f:
        for lineno, raw in enumerate(f, start=1):
            where = f"{path}:{lineno}"
            if len(raw) > MAX_LINE_BYTES:
                raise LogFormatError(f"{where}: line longer than {MAX_LINE_BYTES} bytes")
            try:
                line = raw.decode("ascii")
            except UnicodeDecodeError as exc:
                raise LogFormatError(f"{where}: not ASCII text") from exc
            tok = line.split()
            if not tok or tok[0].startswith("#"):
                continue
            if tok[0] == "FLASER":
                yield from _flaser(tok, where, max_range_m)
            elif tok[0] == "ROBOTLASER1":
                yield from _robotlaser(tok, where, max_range_m)
            elif tok[0] == "ODOM":
                yield from _odom(tok, where)
            elif _MESSAGE_NAME.fullmatch(tok[0]) is None:
                raise LogFormatError(f"{where}: not a CARMEN message ({tok[0][:20]!r})")


def looks_like_carmen(head: bytes) -> bool:
    """True when the first non-comment line of ``head`` starts with a CARMEN keyword."""
    for line in head.split(b"\n"):
        stripped = line.strip()
        if not stripped or stripped.startswith(b"#"):
            continue
        return stripped.split(maxsplit=1)[0] in KEYWORDS
    return False


def count_scans(path: str | Path) -> int:
    """Number of FLASER and ROBOTLASER1 lines."""
    with Path(path).open("rb") as f:
        return sum(1 for line in f if line.startswith((b"FLASER", b"ROBOTLASER1")))
