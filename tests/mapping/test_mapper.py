"""The Mapper and its pose sources: encoders, logged odometry (interpolated), compass fusion."""

from __future__ import annotations

import math
import sys
import types
from typing import Any

import numpy as np
import pytest

from mapping.config import ConfigError, RobotConfig, robot_config_from_dict
from mapping.frames import LaserMount, sensor_pose
from mapping.grid import OccupancyGrid
from mapping.logs import EncoderEvent, ScanEvent, open_log
from mapping.mapper import Mapper
from mapping.odometry import EncoderOdometry
from mapping.pose import OdometryPoseSource, make_pose_source
from mapping.replay import ordered_for_mapping, preprocess_event
from mapping.types import Beams, CompassSample, EncoderSample, OdometryPoseSample, Pose2D
from tests.util import FIXTURES

S = 1_000_000_000


def beams(stamp_ns: int, ranges: list[float] | None = None) -> Beams:
    r = np.asarray(ranges if ranges is not None else [2.0, 2.0, 2.0], dtype=np.float64)
    angles = np.linspace(-0.5, 0.5, len(r))
    return Beams(stamp_ns, angles, r, np.ones(len(r), dtype=np.bool_))


def mines_config(**pose: Any) -> RobotConfig:
    return robot_config_from_dict({"pose_source": pose.get("source", "odometry")}, preset="breezyslam")


def test_mapper_on_exp2_head_follows_encoder_dead_reckoning() -> None:
    cfg = mines_config()
    mapper = Mapper(cfg, keep_trajectory=True)
    reference = EncoderOdometry(cfg.kinematics)
    versions = []
    for event in open_log(FIXTURES / "exp2_head.dat").events():
        if isinstance(event, EncoderEvent):
            mapper.on_encoders(event.sample)
            reference.update(event.sample)
        elif isinstance(event, ScanEvent):
            update = mapper.on_scan(preprocess_event(event, cfg.preprocess))
            assert update.pose == reference.pose
            assert update.stamp_ns == event.stamp_ns
            versions.append(update.change.version)
    assert mapper.scans == 60
    assert mapper.trajectory is not None and len(mapper.trajectory) == 60
    assert versions == sorted(versions) and versions[-1] > 0
    occ = mapper.grid.occupancy()
    assert (occ > 65).sum() > 100 and (occ == 0).sum() + ((occ > 0) & (occ < 50)).sum() > 1000
    # The robot moved in this slice, and the map knows the laser sits 145 mm ahead.
    assert reference.distance_m > 0.5


def test_scan_is_integrated_at_the_laser_pose() -> None:
    cfg = robot_config_from_dict(
        {"grid": {"width_cells": 100, "height_cells": 100, "resolution_m": 0.1}, "laser_mount": {"x_m": 1.0}}
    )
    mapper = Mapper(cfg)
    mapper.on_scan(Beams(0, np.array([0.0]), np.array([2.0]), np.array([True])))
    # Robot at the origin facing +x, laser 1 m ahead, a 2 m beam: the hit is at x = 3 m.
    hit = mapper.grid.world_to_cell(3.05, 0.05)
    assert hit is not None
    assert mapper.grid.occupancy()[hit[1], hit[0]] > 50
    behind = mapper.grid.world_to_cell(0.55, 0.05)
    assert behind is not None and mapper.grid.occupancy()[behind[1], behind[0]] == -1


def test_odometry_poses_are_interpolated_to_the_scan_stamp() -> None:
    source = OdometryPoseSource(RobotConfig(), use_compass=False)
    source.on_odometry_pose(OdometryPoseSample(10 * S, Pose2D(5.0, 5.0, 1.0)))
    source.on_odometry_pose(OdometryPoseSample(12 * S, Pose2D(5.0, 7.0, 1.4)))
    grid = OccupancyGrid()
    # The first odometry pose is the world origin: the map starts where the log starts.
    pose, cov = source.on_scan(beams(11 * S), grid, LaserMount())
    assert cov is None
    # Halfway: 1 m along odometry's +y, which is the robot's frame rotated by 1 rad.
    assert pose.theta_rad == pytest.approx(0.2)
    assert math.hypot(pose.x_m, pose.y_m) == pytest.approx(1.0)
    assert pose.x_m == pytest.approx(math.cos(-1.0 + math.pi / 2))
    assert pose.y_m == pytest.approx(math.sin(-1.0 + math.pi / 2))
    # Past the last sample the last pose is held.
    later, _ = source.on_scan(beams(20 * S), grid, LaserMount())
    assert later.theta_rad == pytest.approx(0.4)
    assert source.pose == later


def test_heading_interpolation_takes_the_short_way_across_the_wrap() -> None:
    source = OdometryPoseSource(RobotConfig(), use_compass=False)
    source.on_odometry_pose(OdometryPoseSample(0, Pose2D(0.0, 0.0, math.pi - 0.1)))
    source.on_odometry_pose(OdometryPoseSample(2 * S, Pose2D(0.0, 0.0, -math.pi + 0.1)))
    pose, _ = source.on_scan(beams(1 * S), OccupancyGrid(), LaserMount())
    assert pose.theta_rad == pytest.approx(0.1)


def test_replay_order_holds_scans_until_odometry_passes_them() -> None:
    from mapping.logs import OdometryEvent

    scan = ScanEvent(
        __import__("mapping.types", fromlist=["RangeScan"]).RangeScan(
            11 * S, np.zeros(1), np.ones(1), np.ones(1, dtype=np.bool_), 80.0
        )
    )
    o1 = OdometryEvent(OdometryPoseSample(10 * S, Pose2D(0, 0, 0)))
    o2 = OdometryEvent(OdometryPoseSample(12 * S, Pose2D(2, 0, 0)))
    assert list(ordered_for_mapping([o1, scan, o2], hold_scans=True)) == [o1, o2, scan]
    assert list(ordered_for_mapping([o1, scan, o2], hold_scans=False)) == [o1, scan, o2]
    assert list(ordered_for_mapping([o1, scan], hold_scans=True)) == [o1, scan]


def test_fused_source_mixes_the_compass_heading_change() -> None:
    cfg = robot_config_from_dict(
        {
            "kinematics": {"wheel_radius_m": 0.1, "encoder_ticks_per_rev": 1000, "tread_m": 0.5},
            "fusion": {"compass_weight": 0.8, "smoothing": 1.0},
        }
    )
    fused = make_pose_source(cfg, "fused")
    plain = make_pose_source(cfg, "odometry")
    for source in (fused, plain):
        source.on_compass(CompassSample(0, 3.0, 0.0, 0.0))
        source.on_encoders(EncoderSample(0, 0, 0))
        # Encoders: straight ahead. Compass: turned +0.3 rad, across the +-pi wrap.
        source.on_compass(CompassSample(S // 10, 3.3 - 2 * math.pi, 0.0, 0.0))
        source.on_encoders(EncoderSample(S // 10, 100, 100))
    assert plain.pose.theta_rad == pytest.approx(0.0)
    assert fused.pose.theta_rad == pytest.approx(0.8 * 0.3)


def test_attitude_passes_pitch_and_roll_through() -> None:
    mapper = Mapper(RobotConfig())
    assert mapper.attitude is None
    mapper.on_compass(CompassSample(5, 0.1, 0.25, -0.3))
    assert mapper.attitude is not None
    assert (mapper.attitude.pitch_rad, mapper.attitude.roll_rad, mapper.attitude.stamp_ns) == (0.25, -0.3, 5)


def test_mapper_continues_on_a_given_grid() -> None:
    grid = OccupancyGrid()
    Mapper(RobotConfig(), grid).on_scan(beams(0))
    before = grid.logodds.copy()
    mapper = Mapper(RobotConfig(), grid)
    assert mapper.grid is grid
    mapper.on_scan(beams(1))
    assert not np.array_equal(before, grid.logodds)


def test_scanmatch_source_is_built_from_the_scanmatch_package(monkeypatch: pytest.MonkeyPatch) -> None:
    built: list[Any] = []

    def factory(config: RobotConfig, inner: Any, keep_trajectory: bool = True) -> Any:
        built.append((config, inner, keep_trajectory))
        return inner

    fake = types.ModuleType("mapping.scanmatch")
    fake.make_scanmatch_source = factory  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "mapping.scanmatch", fake)
    cfg = RobotConfig(pose_source="scanmatch")
    source = make_pose_source(cfg)
    assert built and built[0][0] is cfg and isinstance(built[0][1], OdometryPoseSource)
    assert source is built[0][1] and built[0][2] is True
    make_pose_source(cfg, keep_trajectory=False)  # the live server keeps no per-scan trajectory
    assert built[1][2] is False
    monkeypatch.setitem(sys.modules, "mapping.scanmatch", types.ModuleType("mapping.scanmatch"))
    with pytest.raises(
        ConfigError, match=r"pose_source: 'scanmatch' needs mapping\.scanmatch\.make_scanmatch_source"
    ):
        make_pose_source(cfg)
    with pytest.raises(ConfigError, match="pose_source"):
        make_pose_source(cfg, "gps")


def test_encoder_poses_are_interpolated_to_an_older_scan_stamp() -> None:
    cfg = robot_config_from_dict({"kinematics": {"wheel_radius_m": 0.1, "encoder_ticks_per_rev": 1000}})
    source = make_pose_source(cfg, "odometry")
    ticks_per_m = 1000 / (2 * math.pi * 0.1)
    source.on_encoders(EncoderSample(0, 0, 0))
    source.on_encoders(EncoderSample(S // 10, round(ticks_per_m), round(ticks_per_m)))  # 1 m straight
    mid, _ = source.on_scan(beams(S // 40), OccupancyGrid(), LaserMount())
    assert mid.x_m == pytest.approx(0.25, abs=1e-3) and mid.y_m == 0.0
    # A scan newer than every encoder sample gets the latest pose, and so does ``pose``.
    late, _ = source.on_scan(beams(S), OccupancyGrid(), LaserMount())
    assert late.x_m == pytest.approx(1.0, abs=1e-3) and source.pose == late
    source.set_pose(Pose2D(5.0, 5.0, 0.0))
    assert source.on_scan(beams(S // 40), OccupancyGrid(), LaserMount())[0] == Pose2D(5.0, 5.0, 0.0)


def test_the_first_stream_drives_the_pose_and_the_other_is_ignored() -> None:
    source = OdometryPoseSource(RobotConfig(), use_compass=False)
    source.on_encoders(EncoderSample(0, 0, 0))
    source.on_encoders(EncoderSample(S, 1000, 1000))
    moved = source.pose
    source.on_odometry_pose(OdometryPoseSample(2 * S, Pose2D(50.0, 0.0, 1.0)))
    source.on_odometry_pose(OdometryPoseSample(3 * S, Pose2D(90.0, 0.0, 2.0)))
    assert source.on_scan(beams(3 * S), OccupancyGrid(), LaserMount())[0] == moved
    assert source.ignored_samples == 2


def _spin_run(spikes: bool, source_name: str) -> tuple[float, float]:
    """Spin at 0.5 rad/s for 20 s; encoders over-read the turn by 10 %, the compass is noisy.

    Returns the unwrapped fused heading and the true heading at the end.
    """
    cfg = robot_config_from_dict(
        {
            "kinematics": {"wheel_radius_m": 0.1, "encoder_ticks_per_rev": 10_000, "tread_m": 0.5},
            "fusion": {"compass_weight": 0.5, "smoothing": 0.6},
        }
    )
    source = make_pose_source(cfg, source_name)
    rng = np.random.default_rng(7)
    ticks_per_rad = 0.5 / 2 / (2 * math.pi * 0.1 / 10_000)
    rate = 0.5
    events: list[tuple[int, str]] = [(i * S // 20, "enc") for i in range(401)]
    events += [(i * S // 12, "compass") for i in range(241)]
    events.sort()
    heading = 0.0
    last_theta = 0.0
    for k, (t, kind) in enumerate(events):
        true_yaw = rate * t / S
        if kind == "enc":
            ticks = round(1.1 * true_yaw * ticks_per_rad)
            source.on_encoders(EncoderSample(t, -ticks, ticks))
        else:
            yaw = true_yaw + rng.normal(0.0, 0.01)
            if spikes and k % 37 == 0:
                yaw += 1.5
            source.on_compass(CompassSample(t, math.remainder(yaw, 2 * math.pi), 0.0, 0.0))
        theta = source.pose.theta_rad
        heading += math.remainder(theta - last_theta, 2 * math.pi)
        last_theta = theta
    return heading, rate * 20.0


def test_fusion_with_the_compass_halves_the_encoder_heading_drift_despite_spikes() -> None:
    encoders, truth = _spin_run(spikes=False, source_name="odometry")
    fused, _ = _spin_run(spikes=False, source_name="fused")
    fused_spiky, _ = _spin_run(spikes=True, source_name="fused")
    assert encoders - truth == pytest.approx(0.1 * truth, rel=0.01)
    # lambda = 0.5: half of each heading change comes from the compass.
    assert abs(fused - truth) == pytest.approx(0.5 * abs(encoders - truth), rel=0.1)
    # Spikes of 1.5 rad are rejected: the result barely moves.
    assert fused_spiky == pytest.approx(fused, abs=0.03)


@pytest.mark.parametrize("source", ["odometry", "fused"])
def test_without_a_pose_graph_the_map_is_byte_identical_to_the_single_grid(source: str) -> None:
    """``odometry`` and ``fused`` have no loop closures: the mapper keeps no submaps and its
    grid is, byte for byte, the single grid integrated at the same laser poses."""
    cfg = robot_config_from_dict({"pose_source": source}, preset="breezyslam")
    mapper = Mapper(cfg)
    reference = OccupancyGrid(cfg.grid)
    for event in ordered_for_mapping(open_log(FIXTURES / "exp2_head.dat").events(), hold_scans=True):
        if isinstance(event, EncoderEvent):
            mapper.on_encoders(event.sample)
        elif isinstance(event, ScanEvent):
            b = preprocess_event(event, cfg.preprocess)
            update = mapper.on_scan(b)
            reference.integrate(sensor_pose(update.pose, cfg.laser_mount), b)
    assert mapper.scans == 60
    assert mapper.submaps.submaps == {} and not mapper.recompose_due
    assert mapper.recompose() == set()
    assert mapper.grid.logodds.tobytes() == reference.logodds.tobytes()
    assert mapper.grid.occupancy().tobytes() == reference.occupancy().tobytes()
    assert mapper.grid.version == reference.version
