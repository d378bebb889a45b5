"""Reader for ROS bags with ``sensor_msgs/LaserScan`` and ``nav_msgs/Odometry`` (rosbags).

``rosbags.highlevel.AnyReader`` reads ROS 1 bags (and ROS 2 bag folders) without ROS and
decompresses one chunk at a time, so memory stays flat. Events are stamped with the
messages' ``header.stamp`` (for the Freiburg ``.sort.bag`` files that is the CARMEN
``ipc_timestamp`` the relations refer to) and come in bag order.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from mapping.errors import LogFormatError
from mapping.logs.events import LogEvent, OdometryEvent, ScanEvent
from mapping.types import OdometryPoseSample, Pose2D, RangeScan

LASER_SCAN = "sensor_msgs/msg/LaserScan"
ODOMETRY = "nav_msgs/msg/Odometry"
MAX_BEAMS = 1 << 16


def _stamp_ns(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def yaw_from_quaternion(x: float, y: float, z: float, w: float) -> float:
    """Heading (rotation about z) of a unit quaternion."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def shortest_decimal_f64(values: Any) -> np.ndarray:
    """float32 values as float64 of the shortest decimal that rounds to each (up to 9 places).

    A LaserScan stores ranges as float32. A log converted from text (CARMEN's ``1.39``) then
    holds ``1.3899999856948853``; this gives back 1.39, so the bag and its source text read
    to the same float64 numbers (and the same map). Values with no such decimal within 9
    places keep their exact float32 value.
    """
    f32 = np.asarray(values, dtype=np.float32)
    exact = f32.astype(np.float64)
    out = exact.copy()
    todo = np.isfinite(exact)
    for places in range(10):
        if not todo.any():
            break
        cand = np.round(exact, places)
        with np.errstate(over="ignore", invalid="ignore"):
            ok = todo & (cand.astype(np.float32) == f32)
        out[ok] = cand[ok]
        todo &= ~ok
    return out


def _scan_event(msg: Any, where: str) -> ScanEvent:
    raw = np.asarray(msg.ranges)
    ranges = shortest_decimal_f64(raw) if raw.dtype == np.float32 else raw.astype(np.float64)
    n = len(ranges)
    if not 0 < n <= MAX_BEAMS:
        raise LogFormatError(f"{where}: LaserScan with {n} ranges")
    angle_min, increment = float(msg.angle_min), float(msg.angle_increment)
    if not (math.isfinite(angle_min) and math.isfinite(increment)):
        raise LogFormatError(f"{where}: LaserScan angles are not finite")
    angles = angle_min + increment * np.arange(n, dtype=np.float64)
    range_max = float(msg.range_max)
    range_min = float(msg.range_min)
    if not (math.isfinite(range_max) and range_max > 0):
        raise LogFormatError(f"{where}: LaserScan range_max {range_max} is not a positive number")
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(ranges) & (ranges >= range_min) & (ranges < range_max)
    return ScanEvent(RangeScan(_stamp_ns(msg.header), angles, np.where(valid, ranges, 0.0), valid, range_max))


def _odometry_event(msg: Any) -> OdometryEvent:
    p = msg.pose.pose.position
    q = msg.pose.pose.orientation
    yaw = yaw_from_quaternion(float(q.x), float(q.y), float(q.z), float(q.w))
    return OdometryEvent(OdometryPoseSample(_stamp_ns(msg.header), Pose2D(float(p.x), float(p.y), yaw)))


def _open(path: Path) -> Any:
    from rosbags.highlevel import AnyReader

    reader = AnyReader([path])
    try:
        reader.open()
    except Exception as exc:  # rosbags raises several unrelated error types for bad files
        raise LogFormatError(f"{path}: cannot read ROS bag: {exc}") from exc
    return reader


def read_events(path: str | Path) -> Iterator[LogEvent]:
    """Stream the laser scans and odometry poses of a bag as typed events.

    Raises:
        LogFormatError: the bag cannot be opened or decoded, or holds neither a
            ``LaserScan`` nor an ``Odometry`` topic.
    """
    path = Path(path)
    reader = _open(path)
    try:
        connections = [c for c in reader.connections if c.msgtype in (LASER_SCAN, ODOMETRY)]
        if not any(c.msgtype == LASER_SCAN for c in connections):
            raise LogFormatError(f"{path}: the bag has no sensor_msgs/LaserScan topic")
        index = 0
        messages = reader.messages(connections=connections)
        while True:
            try:
                item = next(messages, None)
                if item is None:
                    break
                connection, _, raw = item
                msg = reader.deserialize(raw, connection.msgtype)
            except LogFormatError:
                raise
            except Exception as exc:
                raise LogFormatError(f"{path}: cannot decode message {index + 1}: {exc}") from exc
            index += 1
            if connection.msgtype == LASER_SCAN:
                yield _scan_event(msg, f"{path}: message {index} on {connection.topic}")
            else:
                yield _odometry_event(msg)
    finally:
        reader.close()


def count_scans(path: str | Path) -> int | None:
    """LaserScan message count from the bag index, None when it cannot be read."""
    try:
        reader = _open(Path(path))
    except LogFormatError:
        return None
    try:
        return int(sum(c.msgcount for c in reader.connections if c.msgtype == LASER_SCAN))
    finally:
        reader.close()
