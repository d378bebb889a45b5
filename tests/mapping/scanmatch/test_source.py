"""The ``scanmatch`` pose source end to end on a synthetic drive with drifting odometry."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest

from mapping.config import ConfigError, robot_config_from_dict
from mapping.frames import LaserMount, sensor_pose
from mapping.grid import OccupancyGrid
from mapping.logs import ScanEvent, open_log
from mapping.pose import make_pose_source
from mapping.preprocess import preprocess_urg
from mapping.replay import preprocess_event
from mapping.scanmatch import ScanMatchSource, make_scanmatch_source, scanmatch_config_from_dict
from mapping.scanmatch.source import beams_to_robot_points
from mapping.types import Beams, OdometryPoseSample, Pose2D
from tests.mapping.scanmatch.world import cast, room_world
from tests.mapping.test_logs import write_bag

MOUNT = LaserMount(x_m=0.3, y_m=0.0, yaw_rad=0.0)
ANGLES = np.linspace(-2.09, 2.09, 682)  # a URG-04LX-like 240 degree fan


def _drive() -> list[Pose2D]:
    """A loop around the inner wall of the room, 0.1 m / scan, turning at the corners."""
    waypoints = [(1.5, 1.0), (8.5, 1.0), (8.5, 5.0), (4.0, 7.0), (1.0, 4.0), (1.5, 1.0)]
    poses: list[Pose2D] = []
    for (x0, y0), (x1, y1) in itertools.pairwise(waypoints):
        heading = math.atan2(y1 - y0, x1 - x0)
        n = max(1, round(math.hypot(x1 - x0, y1 - y0) / 0.1))
        for k in range(n):
            f = k / n
            poses.append(Pose2D(x0 + f * (x1 - x0), y0 + f * (y1 - y0), heading))
    return poses


def _beams(truth: Pose2D, stamp_ns: int, rng: np.random.Generator) -> Beams:
    r = cast(room_world(), sensor_pose(truth, MOUNT), ANGLES, 5.6)
    hit = np.isfinite(r)
    ranges = np.where(hit, r + rng.normal(0.0, 0.01, r.shape), 4.0)
    return Beams(stamp_ns, ANGLES, ranges, hit)


def _odometry(truth: list[Pose2D]) -> list[Pose2D]:
    """Odometry that over-reads turns by 8 % and distance by 3 %: it drifts away."""
    odo = [truth[0]]
    for a, b in itertools.pairwise(truth):
        rel = b.relative_to(a)
        odo.append(odo[-1].compose(Pose2D(1.03 * rel.x_m, 1.03 * rel.y_m, 1.08 * rel.theta_rad + 0.002)))
    return odo


def _grid() -> OccupancyGrid:
    from mapping.grid import GridConfig

    return OccupancyGrid(GridConfig())


def test_scanmatch_source_removes_odometry_drift() -> None:
    config = robot_config_from_dict({"pose_source": "scanmatch"})
    source = make_pose_source(config)
    assert isinstance(source, ScanMatchSource)
    truth = _drive()
    odo = _odometry(truth)
    rng = np.random.default_rng(5)
    grid = _grid()
    errors_sm, errors_odo = [], []
    for k, (t, o) in enumerate(zip(truth, odo, strict=True)):
        stamp = (k + 1) * 100_000_000
        source.on_odometry_pose(OdometryPoseSample(stamp, o))
        pose, cov = source.on_scan(_beams(t, stamp, rng), grid, MOUNT)
        assert cov is not None and cov.shape == (3, 3)
        # The inner source starts at the origin: compare in the frame of the start.
        t0 = t.relative_to(truth[0])
        o0 = o.relative_to(odo[0])
        errors_sm.append(math.hypot(pose.x_m - t0.x_m, pose.y_m - t0.y_m))
        errors_odo.append(math.hypot(o0.x_m - t0.x_m, o0.y_m - t0.y_m))
    assert max(errors_odo) > 1.0
    # The first leg runs between the outer wall and the inner one, out of range of the
    # end walls: a corridor, where the estimate rightly follows the odometry (3 % long)
    # along the axis until the end of the inner wall comes into view.
    assert max(errors_sm) < 0.15
    assert float(np.mean(errors_sm)) < 0.08
    # The optimised trajectory has one pose per scan and is as good.
    traj = source.optimized_trajectory()
    assert [s for s, _ in traj] == [(k + 1) * 100_000_000 for k in range(len(truth))]
    rel = [t.relative_to(truth[0]) for t in truth]
    worst = max(math.hypot(p.x_m - t.x_m, p.y_m - t.y_m) for (_, p), t in zip(traj, rel, strict=True))
    assert worst < 0.15


def test_pose_between_scans_follows_the_inner_motion() -> None:
    source = make_pose_source(robot_config_from_dict({"pose_source": "scanmatch"}))
    rng = np.random.default_rng(2)
    grid = _grid()
    start = Pose2D(2.0, 1.0, 0.0)
    source.on_odometry_pose(OdometryPoseSample(100, start))
    first, _ = source.on_scan(_beams(start, 100, rng), grid, MOUNT)
    assert first == Pose2D(0.0, 0.0, 0.0)  # the inner source's origin
    # 0.25 m of odometry after the scan: the live pose moves with it, before any scan.
    source.on_odometry_pose(OdometryPoseSample(200, Pose2D(2.25, 1.0, 0.0)))
    live = source.pose
    assert live.x_m == pytest.approx(0.25, abs=1e-9)
    assert live.y_m == pytest.approx(0.0, abs=1e-9)


def test_unknown_scanmatch_setting_names_the_key() -> None:
    config = robot_config_from_dict({"scanmatch": {"no_such_knob": 1}})
    with pytest.raises(ConfigError, match=r"scanmatch\.no_such_knob"):
        make_scanmatch_source(config, make_pose_source(config, "fused"))
    bad = robot_config_from_dict({"scanmatch": {"resolution_m": -0.05}})
    with pytest.raises(ConfigError, match=r"scanmatch\.resolution_m"):
        make_scanmatch_source(bad, make_pose_source(bad, "fused"))


def test_set_pose_starts_a_new_session_and_keeps_the_old_trajectory() -> None:
    source = make_pose_source(robot_config_from_dict({"pose_source": "scanmatch"}))
    assert isinstance(source, ScanMatchSource)
    rng = np.random.default_rng(3)
    grid = _grid()
    truth = _drive()[:5]
    for k, t in enumerate(truth):
        source.on_odometry_pose(OdometryPoseSample((k + 1) * 100, t))
        source.on_scan(_beams(t, (k + 1) * 100, rng), grid, MOUNT)
    anchor = Pose2D(10.0, -3.0, 1.0)
    source.set_pose(anchor)
    assert source.pose == anchor
    source.on_odometry_pose(OdometryPoseSample(700, truth[-1]))
    pose, _ = source.on_scan(_beams(truth[-1], 700, rng), grid, MOUNT)
    assert pose.x_m == pytest.approx(anchor.x_m, abs=1e-9)
    assert pose.theta_rad == pytest.approx(anchor.theta_rad, abs=1e-9)
    assert [s for s, _ in source.optimized_trajectory()] == [100, 200, 300, 400, 500, 700]


def test_scans_without_hits_fall_back_to_the_prior() -> None:
    source = make_pose_source(robot_config_from_dict({"pose_source": "scanmatch"}))
    grid = _grid()
    empty = Beams(100, ANGLES, np.full(ANGLES.shape, 4.0), np.zeros(ANGLES.shape, dtype=bool))
    garbage = Beams(200, ANGLES, np.full(ANGLES.shape, np.nan), np.ones(ANGLES.shape, dtype=bool))
    source.on_odometry_pose(OdometryPoseSample(100, Pose2D(0.0, 0.0, 0.0)))
    source.on_odometry_pose(OdometryPoseSample(200, Pose2D(0.4, 0.0, 0.1)))
    source.on_scan(empty, grid, MOUNT)
    pose, cov = source.on_scan(garbage, grid, MOUNT)
    assert pose.x_m == pytest.approx(0.4) and pose.theta_rad == pytest.approx(0.1)
    assert cov is not None and np.all(np.isfinite(cov))


def _corridor_run(footprint_filter: bool) -> float:
    """Drive 12 m down a featureless corridor with exact odometry; final along-axis error."""
    from tests.mapping.scanmatch.world import corridor_world

    config = robot_config_from_dict(
        {"pose_source": "scanmatch", "scanmatch": {"footprint_filter": footprint_filter}}
    )
    source = make_pose_source(config)
    grid = _grid()
    world = corridor_world(length_m=80.0, width_m=2.0)
    rng = np.random.default_rng(7)
    pose = Pose2D(0.0, 0.0, 0.0)
    for k in range(120):
        truth = Pose2D(-20.0 + 0.1 * k, 0.0, 0.0)
        stamp = (k + 1) * 100_000_000
        source.on_odometry_pose(OdometryPoseSample(stamp, truth))
        r = cast(world, sensor_pose(truth, MOUNT), ANGLES, 5.6)
        hit = np.isfinite(r)
        beams = Beams(stamp, ANGLES, np.where(hit, r + rng.normal(0.0, 0.01, r.shape), 4.0), hit)
        pose, _ = source.on_scan(beams, grid, MOUNT)
    return abs(pose.x_m - 0.1 * 119)


def test_corridor_drive_does_not_crawl_behind_exact_odometry() -> None:
    # Hits beyond the mapped stretch of wall would pull each match backwards; the
    # footprint filter leaves them out, so the estimate keeps up with the odometry.
    assert _corridor_run(footprint_filter=True) < 0.1
    assert _corridor_run(footprint_filter=False) > 0.3


# --- no-returns are never hits, whichever way the scan came in ---------------------------

FREIBURG = robot_config_from_dict({}, preset="freiburg")


def _matcher_ranges(beams: Beams) -> list[float]:
    """The ranges of the points the scan matcher gets from ``beams`` (laser at the centre)."""
    sm = scanmatch_config_from_dict(None)
    points = beams_to_robot_points(beams, FREIBURG.laser_mount, sm)
    return sorted(round(float(r), 3) for r in np.hypot(points[:, 0], points[:, 1]))


def test_a_bag_reading_at_or_above_range_max_is_no_hit(tmp_path: Path) -> None:
    bag = tmp_path / "max.bag"
    # range_max is 80.0: 80.0 itself and the SICK's 81.91 are no-returns.
    write_bag(bag, ranges=(1.0, 1.0, 80.0, 2.5, 2.5, 81.91, 29.0, 29.0))
    scans = [e for e in open_log(bag).events() if isinstance(e, ScanEvent)]
    assert len(scans) == 4
    for event in scans:
        ranges = _matcher_ranges(preprocess_event(event, FREIBURG.preprocess))
        assert ranges == [1.0, 1.0, 2.5, 2.5, 29.0, 29.0]


def test_a_carmen_maximum_range_reading_is_no_hit(tmp_path: Path) -> None:
    clf = tmp_path / "max.clf"
    # A lone 81.91 between two hits stays a no-return: the noise rule that fills a lone
    # gap (a URG dropout) must not turn a maximum-range reading into a wall.
    ranges = "1.0 1.0 80.0 81.91 2.5 2.5 81.91 3.0 3.0"
    clf.write_text(f"FLASER 9 {ranges} 0.0 0.0 0.0 0.0 0.0 0.0 100.5 host 100.5\n")
    scans = [e for e in open_log(clf).events() if isinstance(e, ScanEvent)]
    assert len(scans) == 1
    assert _matcher_ranges(preprocess_event(scans[0], FREIBURG.preprocess)) == [1.0, 1.0, 2.5, 2.5, 3.0, 3.0]


def test_a_live_urg_no_echo_error_code_or_overrange_is_no_hit() -> None:
    cfg = robot_config_from_dict({})
    # 0 = no echo, 7 = an error code, 4800 mm beyond d_th (4 m) becomes a free ray.
    raw = [1000, 1010, 0, 0, 7, 7, 1500, 1510, 4800, 4800, 2000, 2010]
    beams = preprocess_urg(raw, 44, 1, 1, cfg.preprocess)
    sm = scanmatch_config_from_dict(None)
    points = beams_to_robot_points(beams, LaserMount(0.0, 0.0, 0.0), sm)
    ranges = sorted(round(float(r), 3) for r in np.hypot(points[:, 0], points[:, 1]))
    assert ranges == [1.0, 1.01, 1.5, 1.51, 2.0, 2.01]
