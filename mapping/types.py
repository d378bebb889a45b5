"""Small value types shared across the mapping core and its users.

Conventions: SI units, radians, integer nanosecond timestamps. Frames follow REP-103:
x forward, y left, angles counter-clockwise positive. A pose ``Pose2D`` given "in the
world frame" is T_world_robot: the robot's centre position and heading in the map frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


def wrap_angle(angle_rad: float) -> float:
    """Wrap an angle to [-pi, pi)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True, slots=True)
class Pose2D:
    """A planar pose T_world_body: position in metres and heading in radians."""

    x_m: float
    y_m: float
    theta_rad: float

    def compose(self, other: Pose2D) -> Pose2D:
        """Return self * other (apply ``other``, expressed in this pose's frame)."""
        c, s = math.cos(self.theta_rad), math.sin(self.theta_rad)
        return Pose2D(
            self.x_m + c * other.x_m - s * other.y_m,
            self.y_m + s * other.x_m + c * other.y_m,
            wrap_angle(self.theta_rad + other.theta_rad),
        )

    def inverse(self) -> Pose2D:
        """Return the inverse transform."""
        c, s = math.cos(self.theta_rad), math.sin(self.theta_rad)
        return Pose2D(
            -(c * self.x_m + s * self.y_m),
            -(-s * self.x_m + c * self.y_m),
            wrap_angle(-self.theta_rad),
        )

    def relative_to(self, base: Pose2D) -> Pose2D:
        """Return this pose expressed in the frame of ``base`` (base^-1 * self)."""
        return base.inverse().compose(self)


@dataclass(frozen=True, slots=True)
class RangeScan:
    """One planar laser scan in the laser frame, before preprocessing.

    ``angles_rad[i]`` is beam i's bearing (0 = laser forward, CCW positive) and
    ``ranges_m[i]`` its measured range. Beams without a valid distance (URG error
    codes below 20 mm, zero = no echo) carry ``ranges_m = 0`` and ``valid = False``.
    ``stamp_ns`` is the scan's own time (device time mapped to host time when live,
    the log's stamp on replay).
    """

    stamp_ns: int
    angles_rad: FloatArray
    ranges_m: FloatArray
    valid: BoolArray
    max_range_m: float


@dataclass(frozen=True, slots=True)
class Beams:
    """Preprocessed beams ready for grid integration, in the laser frame.

    ``hit[i]`` True: the beam ended on an obstacle at ``ranges_m[i]`` (mark the end cell
    occupied, the cells before it free). ``hit[i]`` False: no obstacle along the beam as
    far as ``ranges_m[i]`` (free ray only; the paper's "no obstacle" flag).
    """

    stamp_ns: int
    angles_rad: FloatArray
    ranges_m: FloatArray
    hit: BoolArray


@dataclass(frozen=True, slots=True)
class EncoderSample:
    """Cumulative left/right encoder counts (raw, may wrap at 32 bits) at ``stamp_ns``."""

    stamp_ns: int
    left_count: int
    right_count: int


@dataclass(frozen=True, slots=True)
class CompassSample:
    """Compass/AHRS attitude at ``stamp_ns``: yaw (CCW from the compass zero), pitch, roll."""

    stamp_ns: int
    yaw_rad: float
    pitch_rad: float
    roll_rad: float


@dataclass(frozen=True, slots=True)
class OdometryPoseSample:
    """An already-integrated odometry pose (as in ROS ``nav_msgs/Odometry`` or CARMEN ODOM)."""

    stamp_ns: int
    pose: Pose2D
