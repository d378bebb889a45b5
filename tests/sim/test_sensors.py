"""Sensor models: URG steps and codes, compass attitude, GPS; seeded runs repeat."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mapping.types import Pose2D
from sim.sensors import (
    URG_CODE_LOW_INTENSITY,
    URG_CODE_NO_ECHO,
    URG_FRONT_STEP,
    URG_STEPS,
    CompassParams,
    GpsParams,
    LaserParams,
    SimCompass,
    SimGps,
    SimLaser,
    urg_step_angles_rad,
)
from sim.simulation import SimConfig, Simulation
from sim.world import box_world, corridor_office_world

NOISELESS = LaserParams(noise_floor_m=0.0, noise_fraction=0.0, dropout_prob=0.0)


def test_step_angles_follow_the_urg_04lx_geometry() -> None:
    a = urg_step_angles_rad()
    assert a.shape == (769,)
    assert a[URG_FRONT_STEP] == 0.0
    assert math.degrees(a[44]) == pytest.approx(-119.53125)
    assert math.degrees(a[725]) == pytest.approx(119.8828125)
    assert math.degrees(a[768]) == pytest.approx(135.0)


def test_laser_sees_walls_at_known_distances_from_its_mount() -> None:
    world = box_world(4.0, 4.0, 0.05)  # inner wall faces at 0.05 and 3.95
    laser = SimLaser(world, NOISELESS, np.random.default_rng(0))
    robot = Pose2D(2.0, 2.0, 0.0)  # laser 0.3 m ahead: at x = 2.3
    mm = laser.ranges_mm(robot)
    assert mm.dtype == np.uint32 and mm.shape == (URG_STEPS,)
    assert mm[URG_FRONT_STEP] == 1650
    assert mm[URG_FRONT_STEP + 256] == 1950  # +90 degrees: left wall
    assert mm[URG_FRONT_STEP - 256] == 1950


def test_nothing_within_range_returns_the_no_echo_code() -> None:
    world = box_world(20.0, 20.0, 0.05)
    laser = SimLaser(world, NOISELESS, np.random.default_rng(0))
    mm = laser.ranges_mm(Pose2D(10.0, 10.0, 0.0))
    assert np.all(mm == URG_CODE_NO_ECHO)


def test_range_noise_and_dropouts_have_the_configured_size() -> None:
    world = box_world(4.0, 4.0, 0.05)
    params = LaserParams(noise_floor_m=0.01, noise_fraction=0.01, dropout_prob=0.05)
    laser = SimLaser(world, params, np.random.default_rng(1))
    scans = np.stack([laser.ranges_mm(Pose2D(2.0, 2.0, 0.0)) for _ in range(200)])
    front = scans[:, URG_FRONT_STEP]
    valid = front[front >= 20].astype(float)
    assert abs(valid.mean() - 1650) < 3.0
    assert 13.0 < valid.std() < 20.0  # 1 % of 1.65 m
    drop_rate = float(np.mean(scans == URG_CODE_LOW_INTENSITY))
    assert 0.04 < drop_rate < 0.06


def test_compass_follows_heading_with_offset_and_the_ramp_tilt() -> None:
    world = corridor_office_world()
    params = CompassParams(
        yaw_offset_rad=0.2, yaw_noise_std_rad=0.0, disturbance_std_rad=0.0, tilt_noise_std_rad=0.0
    )
    compass = SimCompass(params, np.random.default_rng(0))
    yaw, pitch, roll = compass.read(world, Pose2D(6.0, 2.2, 3.0))
    assert yaw == pytest.approx(3.2 - 2 * math.pi)
    assert pitch == pytest.approx(-math.radians(8.0) * math.cos(3.0))
    assert roll == pytest.approx(-math.radians(8.0) * math.sin(3.0))


def test_compass_disturbance_wanders_slowly_with_the_configured_spread() -> None:
    params = CompassParams(disturbance_std_rad=math.radians(2.0), disturbance_tau_s=10.0)
    compass = SimCompass(params, np.random.default_rng(3))
    values = []
    for _ in range(60_000):  # 600 s at 100 Hz
        compass.step(0.01)
        values.append(compass.disturbance_rad)
    v = np.array(values)
    assert math.radians(1.0) < v.std() < math.radians(3.0)
    lag_1s = np.corrcoef(v[:-100], v[100:])[0, 1]
    assert lag_1s > 0.8  # slow: exp(-1 s / 10 s) = 0.9 for this time constant


def test_gps_fix_moves_with_the_robot_on_the_tangent_plane() -> None:
    gps = SimGps(GpsParams(noise_std_m=0.0), np.random.default_rng(0))
    lat0, lon0 = gps.fix(Pose2D(0.0, 0.0, 0.0)) or (0.0, 0.0)
    lat1, lon1 = gps.fix(Pose2D(0.0, 111.195, 0.0)) or (0.0, 0.0)
    assert lat1 - lat0 == pytest.approx(0.001, rel=1e-3)
    assert lon1 == lon0
    assert SimGps(GpsParams(enabled=False), np.random.default_rng(0)).fix(Pose2D(0, 0, 0)) is None


def _drive(seed: int) -> tuple[list[Pose2D], list[np.ndarray], list[tuple[float, float, float]]]:
    sim = Simulation(SimConfig(seed=seed))
    poses, scans, headings = [], [], []
    sim.command_tracks(0.3, 0.28)
    for i in range(300):
        sim.step()
        if i % 10 == 0:
            poses.append(sim.true_pose())
            scans.append(sim.laser_ranges_mm())
            headings.append(sim.compass_reading())
    return poses, scans, headings


def test_the_same_seed_gives_the_same_run_and_another_seed_does_not() -> None:
    a, b, c = _drive(5), _drive(5), _drive(6)
    assert a[0] == b[0]
    assert all(np.array_equal(x, y) for x, y in zip(a[1], b[1], strict=True))
    assert a[2] == b[2]
    assert a[0] != c[0]
    assert not all(np.array_equal(x, y) for x, y in zip(a[1], c[1], strict=True))


def test_advance_to_steps_at_the_fixed_rate_and_skips_huge_jumps() -> None:
    sim = Simulation(SimConfig(step_hz=100.0))
    assert sim.advance_to(95_000_000) == 9
    assert sim.now_ns == 90_000_000
    assert sim.advance_to(10**12, max_steps=5) == 5
    assert sim.now_ns == 10**12
