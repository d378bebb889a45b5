"""The pose graph as arrays: exact round trips, refused damage, and resuming after a restart."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mapping.errors import MapFileError
from mapping.scanmatch import graph_store
from mapping.scanmatch.config import ScanMatchConfig
from mapping.scanmatch.graph_slam import GraphSlam
from mapping.scanmatch.graph_store import GraphState
from mapping.types import Pose2D
from tests.mapping.scanmatch.world import room_lap, room_world, scan_points


def _drive(slam: GraphSlam, path: list[Pose2D], odo: Pose2D, stamp0: int, seed: int) -> Pose2D:
    """Drive ``path`` with odometry 3 % long and 5 % over-turning; returns the odometry."""
    world = room_world()
    rng = np.random.default_rng(seed)
    prev = path[0]
    for i, truth in enumerate(path):
        rel = truth.relative_to(prev)
        prev = truth
        odo = odo.compose(Pose2D(1.03 * rel.x_m, 1.03 * rel.y_m, 1.05 * rel.theta_rad))
        slam.step(stamp0 + i * 100_000_000, odo, scan_points(world, truth, noise_m=0.01, rng=rng))
    return odo


@pytest.fixture(scope="module")
def lap_slam() -> GraphSlam:
    slam = GraphSlam(ScanMatchConfig())
    lap = room_lap()
    _drive(slam, lap + lap[:30], lap[0], 0, 1)
    assert slam.loops_closed >= 1
    return slam


def test_a_real_graph_round_trips_exactly(lap_slam: GraphSlam) -> None:
    state = graph_store.snapshot(lap_slam)
    assert len(state) == len(lap_slam.graph) and state.edge_robust.any()  # closures kept as robust
    back = graph_store.from_arrays(graph_store.to_arrays(state))
    assert back.equals(state)
    slam = graph_store.restore(back, ScanMatchConfig())
    again = graph_store.snapshot(slam)
    assert again.equals(state)
    np.testing.assert_array_equal(slam.graph.poses_array(), lap_slam.graph.poses_array())
    assert slam.optimized_trajectory() == lap_slam.optimized_trajectory()
    # The restored graph optimises to what the original does (same edges, kernel, weights).
    lap_slam_copy = graph_store.restore(state, ScanMatchConfig())
    assert slam.graph.optimize(3) == pytest.approx(lap_slam_copy.graph.optimize(3), rel=1e-12)


def test_a_restored_graph_resumes_and_a_later_closure_moves_the_nodes_before_the_restart() -> None:
    lap = room_lap()
    first = GraphSlam(ScanMatchConfig())
    # Most of a lap, then a "restart": save, restore, re-localize at the true pose.
    _drive(first, lap[:110], lap[0], 0, 2)
    assert first.loops_closed == 0
    state = graph_store.from_arrays(graph_store.to_arrays(graph_store.snapshot(first)))
    slam = graph_store.restore(state, ScanMatchConfig())
    n_before = len(slam.graph)
    before = slam.graph.poses_array().copy()
    here = lap[110]
    graph_store.resume(slam, here)
    # Odometry restarts at the localized pose; the drive closes the lap where it started.
    _drive(slam, lap[110:] + lap[:40], here, 20_000_000_000, 3)
    assert len(slam.graph) > n_before
    # The first new keyframe joins an old node (the graph stays connected).
    join = [e for e in slam.graph.edges if e.j == n_before]
    assert len(join) == 1 and join[0].i < n_before
    assert slam.loops_closed >= 1
    moved = np.hypot(*(slam.graph.poses_array()[:n_before, :2] - before[:, :2]).T)
    # The closure after the restart moved nodes mapped before it (by millimetres here: the
    # room is easy to track, so there was little drift to correct; unconnected, they could
    # not move at all).
    assert moved.max() > 1e-3 and int((moved > 1e-4).sum()) > n_before // 2


def test_resume_on_an_empty_graph_is_a_fresh_start() -> None:
    slam = GraphSlam(ScanMatchConfig())
    graph_store.resume(slam, Pose2D(1.0, 2.0, 0.5))
    step = slam.step(0, Pose2D(1.0, 2.0, 0.5), scan_points(room_world(), Pose2D(1.0, 2.0, 0.5)))
    assert step.pose == Pose2D(1.0, 2.0, 0.5) and len(slam.graph) == 1 and not slam.graph.edges


finite = st.floats(-1e3, 1e3, allow_nan=False)


@st.composite
def states(draw: st.DrawFn) -> GraphState:
    n = draw(st.integers(0, 6))
    m = draw(st.integers(0, 8)) if n >= 2 else 0
    ij = []
    for _ in range(m):
        i = draw(st.integers(0, n - 1))
        j = draw(st.integers(0, n - 2))
        ij.append((i, j if j < i else j + 1))
    sizes = [draw(st.integers(0, 4)) for _ in range(n)]
    s = draw(st.integers(0, 5)) if n else 0

    def arr(shape: tuple[int, ...]) -> np.ndarray:
        size = int(np.prod(shape))
        return np.array(draw(st.lists(finite, min_size=size, max_size=size)), dtype=np.float64).reshape(shape)

    return GraphState(
        poses=arr((n, 3)),
        edge_ij=np.array(ij, dtype=np.int64).reshape(m, 2),
        edge_z=arr((m, 3)),
        edge_info=arr((m, 3, 3)),
        edge_robust=np.array(draw(st.lists(st.booleans(), min_size=m, max_size=m)), dtype=np.bool_),
        cauchy_scale=draw(st.floats(0.1, 10.0)),
        points=arr((sum(sizes), 2)),
        offsets=np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64),
        radius_m=arr((n,)),
        path_m=arr((n,)),
        scan_stamp_ns=np.array(draw(st.lists(st.integers(0, 2**62), min_size=s, max_size=s)), dtype=np.int64),
        scan_keyframe=np.array(
            draw(st.lists(st.integers(0, max(n - 1, 0)), min_size=s, max_size=s)), np.int64
        ),
        scan_rel=arr((s, 3)),
        path_at_close_m=draw(finite),
        loops_closed=draw(st.integers(0, 1000)),
        loops_tried=draw(st.integers(0, 1000)),
        keyframes_merged=draw(st.integers(0, 1000)),
        last_close_kf=draw(st.integers(-(10**9), 1000)),
        last_loop_try=draw(st.integers(-(10**9), 1000)),
    )


@settings(max_examples=60, deadline=None)
@given(states())
def test_any_state_round_trips_through_arrays(state: GraphState) -> None:
    assert graph_store.from_arrays(graph_store.to_arrays(state)).equals(state)


@settings(max_examples=80, deadline=None)
@given(states(), st.data())
def test_a_damaged_array_is_refused_with_a_reason(state: GraphState, data: st.DataObject) -> None:
    arrays = graph_store.to_arrays(state)
    name = data.draw(st.sampled_from(sorted(arrays)))
    damage = data.draw(st.sampled_from(["drop", "dtype", "shape", "nan", "meta"]))
    a = arrays[name]
    if damage == "drop":
        del arrays[name]
    elif damage == "dtype":
        arrays[name] = a.astype(np.complex64) if a.dtype.kind != "U" else np.zeros(2)
    elif damage == "shape":
        arrays[name] = np.zeros((*a.shape, 2), dtype=a.dtype) if a.dtype.kind != "U" else np.array("[1]")
    elif damage == "nan":
        if a.dtype.kind != "f" or a.size == 0:
            return
        b = a.copy()
        b.reshape(-1)[0] = np.nan
        arrays[name] = b
    else:
        arrays[graph_store.PREFIX + "meta"] = np.array('{"cauchy_scale": "x"}')
    with pytest.raises(MapFileError, match="graph"):
        graph_store.from_arrays(arrays)


def test_edges_and_scans_naming_missing_nodes_are_refused(lap_slam: GraphSlam) -> None:
    state = graph_store.snapshot(lap_slam)
    arrays = graph_store.to_arrays(state)
    bad = arrays["graph_edge_ij"].copy()
    bad[0, 1] = len(state)
    with pytest.raises(MapFileError, match="distinct nodes"):
        graph_store.from_arrays({**arrays, "graph_edge_ij": bad})
    kf = arrays["graph_scan_keyframe"].copy()
    kf[-1] = -1
    with pytest.raises(MapFileError, match="missing keyframe"):
        graph_store.from_arrays({**arrays, "graph_scan_keyframe": kf})
    off = arrays["graph_offsets"].copy()
    off[-1] += 1
    with pytest.raises(MapFileError, match="offsets"):
        graph_store.from_arrays({**arrays, "graph_offsets": off})
