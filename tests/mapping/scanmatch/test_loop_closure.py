"""The loop search: finds a revisit far outside the local window, refuses ambiguous ones."""

from __future__ import annotations

import math

import numpy as np

from mapping.scanmatch.config import ScanMatchConfig
from mapping.scanmatch.graph_slam import subsample
from mapping.scanmatch.loop_closure import search_loop
from mapping.scanmatch.matcher import ScanMatcher
from mapping.types import FloatArray, Pose2D
from tests.mapping.scanmatch.world import room_world, scan_points

CFG = ScanMatchConfig()


def _submap(world: FloatArray, poses: list[Pose2D], max_range_m: float = 20.0) -> ScanMatcher:
    sub = ScanMatcher(CFG)
    for p in poses:
        sub.insert(p, scan_points(world, p, max_range_m=max_range_m))
    return sub


def test_a_revisit_far_outside_the_old_window_is_found() -> None:
    world = room_world()
    sub = _submap(world, [Pose2D(2.0 + 0.5 * k, 1.2, 0.0) for k in range(8)])
    truth = Pose2D(4.2, 1.0, math.radians(25.0))
    points = subsample(scan_points(world, truth, noise_m=0.01, rng=np.random.default_rng(2)), 150)
    # The estimate has drifted 2.5 m and 60 degrees: beyond the old +-1.5 m / +-15 deg.
    guess = Pose2D(truth.x_m + 2.0, truth.y_m - 1.5, truth.theta_rad - math.radians(60.0))
    wide = ScanMatchConfig(loop_search_xy_m=4.0, loop_search_theta_rad=math.pi)
    found = search_loop(wide, sub, points, guess)
    assert found.reason == "ok" and found.match is not None
    p = found.match.pose
    assert math.hypot(p.x_m - truth.x_m, p.y_m - truth.y_m) < 0.05
    assert abs(math.remainder(p.theta_rad - truth.theta_rad, 2 * math.pi)) < math.radians(1.0)
    assert found.uniqueness >= wide.loop_min_uniqueness
    # The same search with the window too small to hold the truth finds nothing good.
    narrow = ScanMatchConfig(loop_search_xy_m=0.5, loop_search_theta_rad=math.radians(15.0))
    missed = search_loop(narrow, sub, points, guess)
    assert (
        missed.match is None
        or math.hypot(missed.match.pose.x_m - truth.x_m, missed.match.pose.y_m - truth.y_m) > 0.5
    )


def _identical_rooms(rooms: int = 4, period_m: float = 3.0) -> FloatArray:
    segs = [(0.0, 0.0, rooms * period_m, 0.0)]
    for i in range(rooms):
        a = i * period_m
        segs += [(a + 0.3, 2.0, a + 0.3, 4.0), (a + 0.3, 4.0, a + 2.7, 4.0), (a + 2.7, 4.0, a + 2.7, 2.0)]
        segs += [(a, 2.0, a + 0.3, 2.0), (a + 2.7, 2.0, a + period_m, 2.0), (a + 0.6, 3.4, a + 0.9, 3.7)]
    return np.asarray(segs, dtype=np.float64)


def test_a_match_with_an_equally_good_match_one_room_away_is_refused() -> None:
    world = _identical_rooms()
    sub = _submap(world, [Pose2D(1.0 + 0.5 * k, 1.0, 0.0) for k in range(20)], max_range_m=4.0)
    truth = Pose2D(6.0, 1.0, 0.0)
    points = subsample(scan_points(world, truth, max_range_m=4.0), 150)
    found = search_loop(CFG, sub, points, Pose2D(7.0, 1.0, 0.0))
    assert found.reason == "ambiguous" and found.match is None
    assert found.score > CFG.loop_min_score and found.uniqueness < CFG.loop_min_uniqueness


def test_an_empty_submap_or_scan_is_no_match() -> None:
    points = scan_points(room_world(), Pose2D(5.0, 5.0, 0.0))
    assert search_loop(CFG, ScanMatcher(CFG), points, Pose2D(5.0, 5.0, 0.0)).reason == "empty"
    sub = _submap(room_world(), [Pose2D(5.0, 5.0, 0.0)])
    assert search_loop(CFG, sub, points[:3], Pose2D(5.0, 5.0, 0.0)).reason == "empty"
