"""ScanTrajectory: compact per-scan poses relative to keyframes, composed on the graph."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from mapping.scanmatch.scan_trajectory import ScanTrajectory
from mapping.types import Pose2D

_coord = st.floats(-50.0, 50.0, allow_nan=False)
_angle = st.floats(-math.pi, math.pi, allow_nan=False, exclude_max=True)
_pose = st.builds(Pose2D, _coord, _coord, _angle)


@settings(max_examples=30, deadline=None)
@given(
    nodes=st.lists(_pose, min_size=1, max_size=5),
    scans=st.lists(st.tuples(st.integers(0, 4), _pose), max_size=60),
)
def test_world_poses_are_each_keyframe_composed_with_the_scan(
    nodes: list[Pose2D], scans: list[tuple[int, Pose2D]]
) -> None:
    traj = ScanTrajectory()
    for stamp, (k, rel) in enumerate(scans):
        traj.append(10 * stamp, k % len(nodes), rel)
    node_poses = np.array([[p.x_m, p.y_m, p.theta_rad] for p in nodes])
    out = traj.world_poses(node_poses)
    assert [t for t, _ in out] == [10 * i for i in range(len(scans))]
    for (_, got), (k, rel) in zip(out, scans, strict=True):
        want = nodes[k % len(nodes)].compose(rel)
        assert math.isclose(got.x_m, want.x_m, abs_tol=1e-9)
        assert math.isclose(got.y_m, want.y_m, abs_tol=1e-9)
        d = (got.theta_rad - want.theta_rad + math.pi) % (2 * math.pi) - math.pi
        assert abs(d) < 1e-12 and -math.pi <= got.theta_rad < math.pi


def test_rows_survive_growing_past_the_first_block() -> None:
    traj = ScanTrajectory()
    for i in range(2500):
        traj.append(i, i // 100, Pose2D(0.001 * i, -0.002 * i, 0.0))
    stamps, kf, rel = traj.rows()
    assert len(traj) == 2500 and traj.count == 2500
    np.testing.assert_array_equal(stamps, np.arange(2500))
    np.testing.assert_array_equal(kf, np.arange(2500) // 100)
    np.testing.assert_allclose(rel[:, 0], 0.001 * np.arange(2500))
    np.testing.assert_allclose(rel[:, 1], -0.002 * np.arange(2500))


def test_without_keep_only_the_count_grows() -> None:
    traj = ScanTrajectory(keep=False)
    for i in range(5000):
        traj.append(i, 0, Pose2D(1.0, 2.0, 0.5))
    assert traj.count == 5000 and len(traj) == 0
    assert traj.world_poses(np.zeros((1, 3))) == []
    assert traj.rows()[0].shape == (0,)
