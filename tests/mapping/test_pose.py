"""``mapping/pose.py``: re-anchoring the dead-reckoning source (``set_pose``)."""

from __future__ import annotations

import numpy as np
import pytest

from mapping.config import RobotConfig
from mapping.frames import LaserMount
from mapping.grid import OccupancyGrid
from mapping.pose import OdometryPoseSource
from mapping.types import Beams, OdometryPoseSample, Pose2D

S = 1_000_000_000


def _beams(stamp_ns: int) -> Beams:
    return Beams(stamp_ns, np.zeros(1), np.ones(1), np.zeros(1, dtype=bool))


def test_set_pose_with_logged_odometry_becomes_the_pose_and_later_motion_adds_to_it() -> None:
    source = OdometryPoseSource(RobotConfig(), use_compass=False)
    source.on_odometry_pose(OdometryPoseSample(0, Pose2D(10.0, 0.0, 0.0)))
    source.on_odometry_pose(OdometryPoseSample(S, Pose2D(12.0, 0.0, 0.0)))  # 2 m since the anchor
    source.set_pose(Pose2D(1.0, 1.0, 0.5))
    assert source.pose == Pose2D(1.0, 1.0, 0.5)  # not 2 m further on
    source.on_odometry_pose(OdometryPoseSample(2 * S, Pose2D(13.0, 0.0, 0.0)))  # 1 m ahead
    pose, _ = source.on_scan(_beams(2 * S), OccupancyGrid(), LaserMount())
    assert pose.x_m == pytest.approx(1.0 + np.cos(0.5)) and pose.y_m == pytest.approx(1.0 + np.sin(0.5))
    assert pose.theta_rad == pytest.approx(0.5)
