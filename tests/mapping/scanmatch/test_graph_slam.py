"""GraphSlam on hostile input (random clutter, jumping odometry), and its memory in long runs."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mapping.scanmatch.config import ScanMatchConfig
from mapping.scanmatch.graph_slam import GraphSlam, subsample, voxel_filter
from mapping.types import FloatArray, Pose2D
from tests.mapping.scanmatch.world import room_lap, room_world, scan_points, turning_walk


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n_points=st.integers(0, 400))
def test_random_clutter_and_odometry_jumps_give_finite_poses(seed: int, n_points: int) -> None:
    rng = np.random.default_rng(seed)
    slam = GraphSlam(ScanMatchConfig(search_xy_m=0.2, loop_search_xy_m=0.5))
    odo = Pose2D(0.0, 0.0, 0.0)
    for k in range(40):
        # Mostly small steps, sometimes a wild jump (a wheel slipping, a bad sample).
        scale = 3.0 if rng.random() < 0.1 else 0.1
        odo = odo.compose(Pose2D(*(rng.normal(0.0, scale, 3) * np.array([1.0, 1.0, 0.5]))))
        points = rng.uniform(-8.0, 8.0, (n_points, 2))
        step = slam.step(k, odo, points)
        assert all(math.isfinite(v) for v in (step.pose.x_m, step.pose.y_m, step.pose.theta_rad))
        assert np.all(np.isfinite(step.covariance)) and step.covariance.shape == (3, 3)
    assert len(slam.optimized_trajectory()) == 40


def test_voxel_filter_keeps_one_point_per_cell_in_scan_order() -> None:
    pts = np.array([[0.01, 0.01], [0.02, 0.03], [0.3, 0.0], [0.04, 0.04], [-0.01, 0.0]])
    out = voxel_filter(pts, 0.05)
    np.testing.assert_array_equal(out, pts[[0, 2, 4]])
    np.testing.assert_array_equal(voxel_filter(pts, 0.0), pts)
    assert subsample(np.zeros((10, 2)), 4).shape == (4, 2)
    assert subsample(np.zeros((3, 2)), 4).shape == (3, 2)


def test_keyframe_store_stays_flat_while_the_robot_circles_a_known_room() -> None:
    lap = room_lap()
    world = room_world()
    rng = np.random.default_rng(1)
    slam = GraphSlam(ScanMatchConfig())
    odo, prev = lap[0], lap[0]
    keyframes_after_lap: list[int] = []
    errors: list[float] = []
    for n in range(4):
        for i, truth in enumerate(lap):
            rel = truth.relative_to(prev)
            prev = truth
            # Odometry 3 % long and 5 % over-turning: it drifts, the closures pull it back.
            odo = odo.compose(Pose2D(1.03 * rel.x_m, 1.03 * rel.y_m, 1.05 * rel.theta_rad))
            step = slam.step(
                (n * len(lap) + i) * 100_000_000, odo, scan_points(world, truth, noise_m=0.01, rng=rng)
            )
            errors.append(math.hypot(step.pose.x_m - truth.x_m, step.pose.y_m - truth.y_m))
        keyframes_after_lap.append(len(slam.graph))
    first_lap = keyframes_after_lap[0]
    assert first_lap > 50
    # Growth over the last two laps: without merging each lap adds about one lap's worth
    # (about 70 keyframes, measured); with it, a handful where the path differs a little.
    assert keyframes_after_lap[3] - keyframes_after_lap[1] <= 0.1 * first_lap
    assert len(slam.graph.edges) <= 1.2 * len(slam.graph)
    assert slam.keyframes_merged > 2 * first_lap
    assert slam.loops_closed >= 1
    # The estimate stays good while tracking on the old keyframes.
    assert max(errors[-len(lap) :]) < 0.08
    truth_all = [t for _ in range(4) for t in lap]
    optimised = [p for _, p in slam.optimized_trajectory()]
    assert len(optimised) == len(truth_all)
    assert (
        max(math.hypot(p.x_m - t.x_m, p.y_m - t.y_m) for p, t in zip(optimised, truth_all, strict=True))
        < 0.08
    )


def test_without_merging_the_store_grows_with_everyroom_lap() -> None:
    # The control: the same drive with keyframe_merge off adds about a lap's worth each lap,
    # so the bound above would fail without the merging.
    lap = room_lap()[::2]
    world = room_world()
    slam = GraphSlam(ScanMatchConfig(keyframe_merge=False))
    counts = []
    for n in range(3):
        for i, truth in enumerate(lap):
            slam.step((n * len(lap) + i) * 100_000_000, truth, scan_points(world, truth))
        counts.append(len(slam.graph))
    assert counts[2] - counts[1] > 0.5 * counts[0]


# --- repeated rooms: a wrong closure is offered ------------------------------------------

ROOM_PERIOD_M = 3.0


def _rooms_world(rooms: int = 5, blank_m: float = 14.0) -> FloatArray:
    """A corridor with a row of identical rooms (door, cupboard), then a blank stretch."""
    end = rooms * ROOM_PERIOD_M + blank_m
    segs = [(0.0, 0.0, end, 0.0), (0.0, 0.0, 0.0, 2.0), (end, 0.0, end, 2.0)]
    for i in range(rooms):
        a = i * ROOM_PERIOD_M
        segs += [(a, 2.0, a + 1.0, 2.0), (a + 2.0, 2.0, a + ROOM_PERIOD_M, 2.0)]
        segs += [(a + 0.3, 2.0, a + 0.3, 4.0), (a + 0.3, 4.0, a + 2.7, 4.0), (a + 2.7, 4.0, a + 2.7, 2.0)]
        segs += [(a + 0.6, 3.4, a + 0.9, 3.7)]
    segs += [(rooms * ROOM_PERIOD_M, 2.0, end, 2.0)]
    return np.asarray(segs, dtype=np.float64)


def test_a_wrong_closure_in_a_row_of_identical_rooms_is_rejected() -> None:
    # Out along the corridor and back; the wheels slip (12 % over-reading) on the blank
    # stretch, where the scans cannot see motion along the axis, so on the way back the
    # estimate is about 2.4 m ahead. The old keyframes near the rooms then offer closures
    # one room off (measured: two accepted, each 2.4 m wrong).
    world = _rooms_world()
    end_x = 5 * ROOM_PERIOD_M + 14.0 - 1.5
    out = [Pose2D(1.5 + 0.1 * k, 1.0, 0.0) for k in range(int((end_x - 1.5) / 0.1))]
    turn = [Pose2D(out[-1].x_m, 1.0, math.radians(10 * k)) for k in range(1, 19)]
    back = [Pose2D(out[-1].x_m - 0.1 * k, 1.0, math.pi) for k in range(1, len(out))]
    truth = out + turn + back
    rng = np.random.default_rng(0)
    slam = GraphSlam(ScanMatchConfig())
    odo, prev = truth[0], truth[0]
    for i, t in enumerate(truth):
        rel = t.relative_to(prev)
        prev = t
        scale = 1.12 if t.x_m > 15.5 else 1.0
        odo = odo.compose(Pose2D(scale * rel.x_m, rel.y_m, rel.theta_rad))
        slam.step(i * 100_000_000, odo, scan_points(world, t, max_range_m=4.0, noise_m=0.01, rng=rng))
    assert slam.loops_tried > 0  # closures were offered
    # Every accepted closure must agree with the truth to within a small fraction of a room.
    keyframe_scan = {k: slam.keyframe_stamp_ns(k) // 100_000_000 for k in range(len(slam.graph))}
    for edge in slam.graph.edges:
        if edge.robust:
            z = truth[keyframe_scan[edge.j]].relative_to(truth[keyframe_scan[edge.i]])
            assert math.hypot(edge.z.x_m - z.x_m, edge.z.y_m - z.y_m) < 0.25 * ROOM_PERIOD_M


def _back_and_forth(passes: int) -> list[Pose2D]:
    """Along the room's lower side and back, turning in place at both ends, 0.1 m a scan."""
    out = [Pose2D(1.5 + 0.1 * k, 1.0, 0.0) for k in range(60)]
    turn_a = [Pose2D(7.5, 1.0, math.radians(15.0 * k)) for k in range(1, 13)]
    back = [Pose2D(7.5 - 0.1 * k, 1.0, math.pi) for k in range(60)]
    turn_b = [Pose2D(1.5, 1.0, math.pi + math.radians(15.0 * k)) for k in range(1, 13)]
    return (out + turn_a + back + turn_b) * passes


@pytest.mark.parametrize("loop_closure", [True, False])
def test_keyframe_store_stays_flat_while_the_robot_drives_back_and_forth(loop_closure: bool) -> None:
    # Also without loop closures: the keyframes the robot returns to are still in the local
    # map, so they are merged into rather than duplicated.
    path = _back_and_forth(8)
    per_pass = len(path) // 8
    world = room_world()
    rng = np.random.default_rng(5)
    slam = GraphSlam(ScanMatchConfig(loop_closure=loop_closure))
    counts = []
    for i, truth in enumerate(path):
        slam.step(i * 100_000_000, truth, scan_points(world, truth, noise_m=0.01, rng=rng))
        if (i + 1) % per_pass == 0:
            counts.append(len(slam.graph))
    # One pass makes about 2 x 20 driving keyframes; the turns in place at the ends add a
    # few until the map holds what the scanner sees there (measured 23 with loop closure).
    assert counts[0] > 15
    assert counts[-1] - counts[1] <= 0.1 * counts[0]
    # The control: without merging every pass adds about a pass's worth.
    control = GraphSlam(ScanMatchConfig(loop_closure=loop_closure, keyframe_merge=False))
    for i, truth in enumerate(path[: 3 * per_pass]):
        control.step(i * 100_000_000, truth, scan_points(world, truth))
    assert len(control.graph) > 2.5 * counts[0]


def _drive_turning_walk(config: ScanMatchConfig, n: int) -> tuple[GraphSlam, list[int], float]:
    """The turning random walk with drifting odometry; keyframes after every 1000 scans and
    the largest position error of the last 1000 scans."""
    world = room_world()
    rng = np.random.default_rng(1)
    path = turning_walk(n)
    slam = GraphSlam(config)
    odo, prev = path[0], path[0]
    counts: list[int] = []
    errors: list[float] = []
    for i, truth in enumerate(path):
        rel = truth.relative_to(prev)
        prev = truth
        odo = odo.compose(Pose2D(1.03 * rel.x_m, 1.03 * rel.y_m, 1.05 * rel.theta_rad))
        step = slam.step(i * 100_000_000, odo, scan_points(world, truth, noise_m=0.01, rng=rng))
        errors.append(math.hypot(step.pose.x_m - truth.x_m, step.pose.y_m - truth.y_m))
        if (i + 1) % 1000 == 0:
            counts.append(len(slam.graph))
    return slam, counts, max(errors[-1000:])


@pytest.mark.timeout(900)  # about 10 s of CPU; the default 180 s is short on a loaded machine
def test_turns_in_place_in_a_known_room_do_not_grow_the_keyframe_store() -> None:
    # A random walk through one room, turning in place (often a full turn) before every leg,
    # for 3000 scans: after the first 1000 the room is known at every heading. Measured:
    # 202, 277, 313 keyframes after 1000, 2000, 3000 scans (and 313 after 4000); merging by
    # position and heading alone (before keyframe_cover_*) gave 308, 440, 553 (594 after
    # 4000): 0.37 of the first thousand's keyframes again in the third, against 0.18.
    slam, counts, worst_m = _drive_turning_walk(ScanMatchConfig(), 3000)
    assert counts[2] - counts[1] <= 0.25 * counts[0]
    assert len(slam.graph.edges) <= 1.2 * len(slam.graph)
    assert worst_m < 0.08


@pytest.mark.timeout(900)
def test_without_the_cover_rule_turns_in_place_keep_adding_keyframes() -> None:
    # The control for the bound above (the rule as it was before keyframe_cover_*).
    _, counts, _ = _drive_turning_walk(ScanMatchConfig(keyframe_cover_fraction=0.0), 3000)
    assert counts[2] - counts[1] > 0.3 * counts[0]


def test_without_a_per_scan_trajectory_only_the_keyframes_are_kept() -> None:
    world = room_world()
    lap = room_lap()[:120]
    full = GraphSlam(ScanMatchConfig())
    lean = GraphSlam(ScanMatchConfig(), keep_trajectory=False)
    for i, truth in enumerate(lap):
        a = full.step(i * 100_000_000, truth, scan_points(world, truth))
        b = lean.step(i * 100_000_000, truth, scan_points(world, truth))
        assert a.pose == b.pose  # the same estimate, only less kept
    assert len(full.optimized_trajectory()) == len(lap)
    assert full.stats().trajectory_scans == len(lap) and lean.stats().trajectory_scans == 0
    kept = lean.optimized_trajectory()
    assert len(kept) == len(lean.graph) == lean.stats().keyframes
    by_stamp = dict(full.optimized_trajectory())
    for k, (stamp, pose) in enumerate(kept):
        assert stamp == lean.keyframe_stamp_ns(k)
        assert pose == lean.graph.pose(k)
        assert math.hypot(pose.x_m - by_stamp[stamp].x_m, pose.y_m - by_stamp[stamp].y_m) < 1e-9
