"""Laser -> robot -> world transforms (paper section 2.3) with a configurable laser mount.

Frames are REP-103 (x forward, y left, CCW positive). The paper mounts the laser 0.3 m ahead
of the robot's centre with no yaw (the paper writes this as b = 0.3 m along its forward y
axis; in x-forward terms that is ``x_m = 0.3``). Poses are transforms: ``robot_pose`` is
T_world_robot, ``LaserMount`` is T_robot_laser, ``sensor_pose`` returns T_world_laser.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from mapping.types import Beams, Pose2D

PointArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class LaserMount:
    """Where the laser sits on the robot: T_robot_laser (metres, radians)."""

    x_m: float = 0.3
    y_m: float = 0.0
    yaw_rad: float = 0.0

    def __post_init__(self) -> None:
        for key in ("x_m", "y_m", "yaw_rad"):
            if not math.isfinite(getattr(self, key)):
                raise ValueError(f"{key}: must be finite, got {getattr(self, key)}")

    def as_pose(self) -> Pose2D:
        """The mount as a pose, T_robot_laser."""
        return Pose2D(self.x_m, self.y_m, self.yaw_rad)


def sensor_pose(robot_pose: Pose2D, mount: LaserMount) -> Pose2D:
    """T_world_laser = T_world_robot * T_robot_laser."""
    return robot_pose.compose(mount.as_pose())


def robot_pose_from_sensor(laser_pose: Pose2D, mount: LaserMount) -> Pose2D:
    """Inverse of ``sensor_pose``: T_world_robot from T_world_laser."""
    return laser_pose.compose(mount.as_pose().inverse())


def transform_points(pose: Pose2D, points: npt.ArrayLike) -> PointArray:
    """Apply T (``pose``) to an (N, 2) array of points given in the pose's child frame."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    c, s = math.cos(pose.theta_rad), math.sin(pose.theta_rad)
    out = np.empty_like(p)
    out[:, 0] = pose.x_m + c * p[:, 0] - s * p[:, 1]
    out[:, 1] = pose.y_m + s * p[:, 0] + c * p[:, 1]
    return out


def beams_to_laser_points(beams: Beams) -> PointArray:
    """Beam end points in the laser frame, (N, 2): ``(d cos phi, d sin phi)``."""
    r = np.asarray(beams.ranges_m, dtype=np.float64)
    a = np.asarray(beams.angles_rad, dtype=np.float64)
    return np.stack([r * np.cos(a), r * np.sin(a)], axis=1)


def laser_to_robot(points: npt.ArrayLike, mount: LaserMount) -> PointArray:
    """Laser-frame points (N, 2) to the robot frame."""
    return transform_points(mount.as_pose(), points)


def robot_to_world(points: npt.ArrayLike, robot_pose: Pose2D) -> PointArray:
    """Robot-frame points (N, 2) to the world frame."""
    return transform_points(robot_pose, points)


def laser_to_world(points: npt.ArrayLike, robot_pose: Pose2D, mount: LaserMount) -> PointArray:
    """Laser-frame points (N, 2) straight to the world frame."""
    return transform_points(sensor_pose(robot_pose, mount), points)
