"""Laser -> robot -> world transforms and the laser mount."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from mapping.frames import (
    LaserMount,
    beams_to_laser_points,
    laser_to_robot,
    laser_to_world,
    robot_pose_from_sensor,
    robot_to_world,
    sensor_pose,
)
from mapping.types import Beams, Pose2D

coords = st.floats(-100, 100)
angles = st.floats(-math.pi, math.pi)


def test_paper_mount_is_03m_ahead_without_yaw() -> None:
    m = LaserMount()
    assert (m.x_m, m.y_m, m.yaw_rad) == (0.3, 0.0, 0.0)
    p = sensor_pose(Pose2D(1.0, 2.0, math.pi / 2), m)
    assert (p.x_m, p.y_m, p.theta_rad) == pytest.approx((1.0, 2.3, math.pi / 2))


def test_a_point_ahead_of_the_laser_lands_where_expected() -> None:
    beams = Beams(0, np.array([0.0, math.pi / 2]), np.array([2.0, 1.0]), np.array([True, True]))
    pts = beams_to_laser_points(beams)
    np.testing.assert_allclose(pts, [[2.0, 0.0], [0.0, 1.0]], atol=1e-12)
    mount = LaserMount(0.3, 0.1, math.pi / 2)
    np.testing.assert_allclose(laser_to_robot(pts, mount), [[0.3, 2.1], [-0.7, 0.1]], atol=1e-12)
    robot = Pose2D(5.0, -1.0, math.pi)
    np.testing.assert_allclose(robot_to_world([[1.0, 0.0]], robot), [[4.0, -1.0]], atol=1e-12)
    np.testing.assert_allclose(laser_to_world(pts, robot, mount), [[4.7, -3.1], [5.7, -1.1]], atol=1e-12)


@given(
    x=coords, y=coords, th=angles, mx=st.floats(-1, 1), my=st.floats(-1, 1), myaw=angles, px=coords, py=coords
)
def test_chained_frames_equal_the_composed_sensor_pose(
    x: float, y: float, th: float, mx: float, my: float, myaw: float, px: float, py: float
) -> None:
    robot, mount = Pose2D(x, y, th), LaserMount(mx, my, myaw)
    pts = np.array([[px, py]])
    via_robot = robot_to_world(laser_to_robot(pts, mount), robot)
    np.testing.assert_allclose(laser_to_world(pts, robot, mount), via_robot, atol=1e-9)
    back = robot_pose_from_sensor(sensor_pose(robot, mount), mount)
    assert (back.x_m, back.y_m) == pytest.approx((x, y), abs=1e-9)
    assert math.remainder(back.theta_rad - th, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
    # Distances are preserved (a rigid transform).
    assert math.hypot(*(via_robot[0] - robot_to_world(laser_to_robot([[0.0, 0.0]], mount), robot)[0])) == (
        pytest.approx(math.hypot(px, py), abs=1e-9)
    )


def test_mount_must_be_finite() -> None:
    with pytest.raises(ValueError, match=r"^x_m:"):
        LaserMount(math.nan)
