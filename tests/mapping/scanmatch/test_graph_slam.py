"""GraphSlam on hostile input: random clutter and jumping odometry never break it."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from mapping.scanmatch.config import ScanMatchConfig
from mapping.scanmatch.graph_slam import GraphSlam, subsample, voxel_filter
from mapping.types import Pose2D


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
