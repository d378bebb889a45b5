"""Kinematics of the simulated tracked robot: slip, turning, encoders, arms, collisions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mapping.types import Pose2D
from sim.robot import ArmParams, SimRobot, TrackParams, arc_step
from sim.world import box_world

QUIET = TrackParams(
    slip_left=0.0,
    slip_right=0.0,
    turn_slip=0.0,
    slip_walk_std=0.0,
    speed_noise_std_mps=0.0,
    max_accel_mps2=1e9,
)


def _robot(params: TrackParams = QUIET, seed: int = 0) -> SimRobot:
    world = box_world(40.0, 40.0, 0.1)
    return SimRobot(world, params, ArmParams(), np.random.default_rng(seed), Pose2D(10.0, 20.0, 0.0))


def _run(robot: SimRobot, left: float, right: float, seconds: float, dt: float = 0.01) -> None:
    robot.command_tracks(left, right)
    for _ in range(round(seconds / dt)):
        robot.step(dt)


def test_straight_without_slip_moves_at_the_commanded_speed() -> None:
    robot = _robot()
    _run(robot, 0.3, 0.3, 10.0)
    assert robot.pose.x_m == pytest.approx(13.0)
    assert robot.pose.y_m == pytest.approx(20.0)
    assert robot.pose.theta_rad == pytest.approx(0.0)


def test_slip_shortens_ground_travel_but_not_encoder_travel() -> None:
    params = TrackParams(
        slip_left=0.1,
        slip_right=0.1,
        turn_slip=0.0,
        slip_walk_std=0.0,
        speed_noise_std_mps=0.0,
        max_accel_mps2=1e9,
    )
    robot = _robot(params)
    _run(robot, 0.3, 0.3, 10.0)
    assert robot.pose.x_m - 10.0 == pytest.approx(0.9 * 3.0)
    assert robot.left_travel_m == pytest.approx(3.0)
    left, right = robot.encoder_counts()
    ticks_per_m = params.encoder_ppr / (2 * math.pi * params.wheel_radius_m)
    assert left == right
    assert abs(left - 3.0 * ticks_per_m) <= 1


def test_unequal_slip_curves_toward_the_slipping_side() -> None:
    params = TrackParams(
        slip_left=0.2,
        slip_right=0.0,
        turn_slip=0.0,
        slip_walk_std=0.0,
        speed_noise_std_mps=0.0,
        max_accel_mps2=1e9,
    )
    robot = _robot(params)
    _run(robot, 0.3, 0.3, 1.0)
    # theta' = (v_R - v_L (1 - k_L)) / B = 0.06 / 0.4 rad/s
    assert robot.pose.theta_rad == pytest.approx(0.15)


def test_turn_in_place_rate_is_track_speed_difference_over_tread() -> None:
    robot = _robot()
    _run(robot, -0.2, 0.2, 1.0)
    assert robot.pose.theta_rad == pytest.approx(0.4 / QUIET.tread_m)
    assert robot.pose.x_m == pytest.approx(10.0)


def test_turning_adds_slip_so_the_robot_turns_less_than_its_encoders_say() -> None:
    params = TrackParams(
        slip_left=0.0, slip_right=0.0, turn_slip=0.2, slip_walk_std=0.0, speed_noise_std_mps=0.0
    )
    robot = _robot(params)
    _run(robot, -0.2, 0.2, 2.0)
    encoder_turn = (robot.right_travel_m - robot.left_travel_m) / params.tread_m
    assert robot.pose.theta_rad == pytest.approx(0.8 * encoder_turn)


def test_acceleration_is_limited() -> None:
    params = TrackParams(max_accel_mps2=0.5, speed_noise_std_mps=0.0, slip_walk_std=0.0)
    robot = _robot(params)
    robot.command_tracks(1.0, 1.0)
    robot.step(0.1)
    assert robot.left_speed_mps == pytest.approx(0.05)
    robot.command_tracks(5.0, -5.0)
    assert robot._cmd_left == params.max_speed_mps


def test_arc_step_matches_the_paper_arc_model_and_its_straight_limit() -> None:
    p = arc_step(Pose2D(0.0, 0.0, 0.0), math.pi / 2, math.pi / 2)  # quarter circle of radius 1
    assert (p.x_m, p.y_m, p.theta_rad) == pytest.approx((1.0, 1.0, math.pi / 2))
    q = arc_step(Pose2D(1.0, 2.0, math.pi / 2), 2.0, 0.0)
    assert (q.x_m, q.y_m) == pytest.approx((1.0, 4.0))


def test_arms_follow_targets_at_their_rate() -> None:
    robot = _robot()
    robot.command_arms(math.radians(45), math.radians(-200))
    for _ in range(100):
        robot.step(0.01)
    assert robot.front_arm_rad == pytest.approx(math.radians(30))
    assert robot.rear_arm_rad == pytest.approx(math.radians(-30))
    for _ in range(500):
        robot.step(0.01)
    assert robot.front_arm_rad == pytest.approx(math.radians(45))
    assert robot.rear_arm_rad == pytest.approx(robot.arms.min_rad)


def test_a_wall_stops_the_robot() -> None:
    robot = _robot()
    _run(robot, 0.5, 0.5, 120.0)
    assert robot.collided
    assert 38.0 < robot.pose.x_m + 0.5 < 40.0 - 0.05


def test_noise_and_slip_walk_are_seeded() -> None:
    a, b, c = _robot(TrackParams(), 7), _robot(TrackParams(), 7), _robot(TrackParams(), 8)
    for r in (a, b, c):
        _run(r, 0.3, 0.25, 5.0)
    assert a.pose == b.pose
    assert a.pose != c.pose
