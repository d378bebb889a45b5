"""Our data as Foxglove schema messages (shared by the MCAP recorder and the live bridge).

Frames: ``map`` (the grid's frame), ``base_link`` (T_map_base_link is the estimated pose),
``laser`` (T_base_link_laser is the mount). Timestamps are the samples' integer ns.
"""

from __future__ import annotations

import math
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from mapping.types import Pose2D

URG_FRONT_STEP = 384
URG_RAD_PER_STEP = 2.0 * math.pi / 1024.0


class ScanLike(Protocol):
    """What is needed of a laser scan (``drivers.laser.driver.LaserScanMsg``)."""

    @property
    def host_stamp_ns(self) -> int: ...
    @property
    def device_stamp_ms(self) -> int: ...
    @property
    def first_step(self) -> int: ...
    @property
    def last_step(self) -> int: ...
    @property
    def cluster(self) -> int: ...
    @property
    def ranges_mm(self) -> npt.NDArray[np.uint32]: ...


class GridLike(Protocol):
    """What is needed of ``mapping.grid.OccupancyGrid``."""

    resolution_m: float
    origin_x_m: float
    origin_y_m: float
    width: int
    height: int

    def occupancy(self) -> npt.NDArray[np.int8]: ...


def timestamp(stamp_ns: int) -> Any:
    from foxglove.messages import Timestamp

    return Timestamp(sec=stamp_ns // 1_000_000_000, nsec=stamp_ns % 1_000_000_000)


def planar_pose(x_m: float, y_m: float, theta_rad: float) -> Any:
    """A Foxglove ``Pose`` in the z = 0 plane, rotated by ``theta_rad`` about z."""
    from foxglove.messages import Pose, Quaternion, Vector3

    return Pose(
        position=Vector3(x=x_m, y=y_m, z=0.0),
        orientation=Quaternion(x=0.0, y=0.0, z=math.sin(theta_rad / 2), w=math.cos(theta_rad / 2)),
    )


def laser_scan(scan: ScanLike) -> Any:
    """``foxglove.LaserScan`` in frame ``laser``: metres, error codes as +inf (no return)."""
    from foxglove.messages import LaserScan

    ranges = np.asarray(scan.ranges_mm, dtype=np.uint32)
    cluster = max(1, int(scan.cluster))
    start = (scan.first_step + (cluster - 1) / 2.0 - URG_FRONT_STEP) * URG_RAD_PER_STEP
    end = start + max(len(ranges) - 1, 0) * cluster * URG_RAD_PER_STEP
    metres = np.where(ranges >= 20, ranges * 1e-3, np.inf)
    return LaserScan(
        timestamp=timestamp(int(scan.host_stamp_ns)),
        frame_id="laser",
        pose=planar_pose(0.0, 0.0, 0.0),
        start_angle=start,
        end_angle=end,
        ranges=metres.tolist(),
        intensities=[],
    )


def pose_in_frame(stamp_ns: int, pose: Pose2D) -> Any:
    """``foxglove.PoseInFrame``: T_map_base_link."""
    from foxglove.messages import PoseInFrame

    return PoseInFrame(
        timestamp=timestamp(int(stamp_ns)),
        frame_id="map",
        pose=planar_pose(pose.x_m, pose.y_m, pose.theta_rad),
    )


def frame_transform(stamp_ns: int, parent: str, child: str, pose: Pose2D) -> Any:
    """``foxglove.FrameTransform``: T_parent_child."""
    from foxglove.messages import FrameTransform, Quaternion, Vector3

    h = pose.theta_rad / 2
    return FrameTransform(
        timestamp=timestamp(int(stamp_ns)),
        parent_frame_id=parent,
        child_frame_id=child,
        translation=Vector3(x=pose.x_m, y=pose.y_m, z=0.0),
        rotation=Quaternion(x=0.0, y=0.0, z=math.sin(h), w=math.cos(h)),
    )


def grid(stamp_ns: int, g: GridLike) -> Any:
    """``foxglove.Grid`` in frame ``map``: one int8 ``occupancy`` field (-1 unknown, 0..100),
    row-major with row 0 at the lowest y, origin at cell (0, 0)'s lower-left corner."""
    from foxglove.messages import Grid, PackedElementField, PackedElementFieldNumericType, Vector2

    cells = np.ascontiguousarray(g.occupancy(), dtype=np.int8)
    return Grid(
        timestamp=timestamp(int(stamp_ns)),
        frame_id="map",
        pose=planar_pose(g.origin_x_m, g.origin_y_m, 0.0),
        column_count=int(g.width),
        cell_size=Vector2(x=g.resolution_m, y=g.resolution_m),
        row_stride=int(g.width),
        cell_stride=1,
        fields=[PackedElementField(name="occupancy", offset=0, type=PackedElementFieldNumericType.Int8)],
        data=cells.tobytes(),
    )
