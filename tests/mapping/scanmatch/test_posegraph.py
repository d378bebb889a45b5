"""The pose graph: exact recovery, loop closure pulling drift out, robust loop edges."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mapping.scanmatch.posegraph import Edge, PoseGraph
from mapping.types import Pose2D

INFO = np.diag([1.0 / 0.05**2, 1.0 / 0.05**2, 1.0 / math.radians(1.0) ** 2])


def _square_truth(n_side: int = 10, side_m: float = 5.0) -> list[Pose2D]:
    """Poses driving a square loop counter-clockwise, ending where it started."""
    poses = [Pose2D(0.0, 0.0, 0.0)]
    step = Pose2D(side_m / n_side, 0.0, 0.0)
    turn = Pose2D(0.0, 0.0, math.pi / 2)
    for k in range(4 * n_side):
        p = poses[-1].compose(step)
        if (k + 1) % n_side == 0:
            p = p.compose(turn)
        poses.append(p)
    return poses


def _drifting_graph(truth: list[Pose2D], yaw_bias_rad: float) -> PoseGraph:
    """Odometry edges with a heading bias per step; nodes initialised from that odometry."""
    graph = PoseGraph()
    est = truth[0]
    graph.add_node(est)
    for a, b in itertools.pairwise(truth):
        rel = b.relative_to(a)
        z = Pose2D(rel.x_m, rel.y_m, rel.theta_rad + yaw_bias_rad)
        est = est.compose(z)
        graph.add_node(est)
        graph.add_edge(Edge(len(graph) - 2, len(graph) - 1, z, INFO))
    return graph


def _max_position_error(graph: PoseGraph, truth: list[Pose2D]) -> float:
    p = graph.poses_array()
    return max(math.hypot(p[i, 0] - t.x_m, p[i, 1] - t.y_m) for i, t in enumerate(truth))


def test_consistent_edges_are_a_fixed_point() -> None:
    truth = _square_truth()
    graph = _drifting_graph(truth, 0.0)
    graph.add_edge(Edge(0, len(truth) - 1, truth[-1].relative_to(truth[0]), INFO, robust=True))
    graph.optimize()
    assert _max_position_error(graph, truth) < 1e-6


def test_loop_closure_removes_drift() -> None:
    truth = _square_truth()
    graph = _drifting_graph(truth, math.radians(1.0))
    before = _max_position_error(graph, truth)
    # The robot recognises the start: a loop edge from the first to the last node.
    graph.add_edge(Edge(0, len(truth) - 1, truth[-1].relative_to(truth[0]), INFO * 10, robust=True))
    graph.optimize()
    after = _max_position_error(graph, truth)
    assert before > 1.0
    assert after < 0.2 * before
    # Node 0 is the gauge: it does not move.
    np.testing.assert_allclose(graph.poses_array()[0], [0.0, 0.0, 0.0], atol=1e-9)


def test_a_wrong_robust_loop_edge_bends_less_than_a_plain_one() -> None:
    truth = _square_truth()
    wrong = Pose2D(2.0, -1.5, 0.4)  # a false closure far from the truth
    errors = {}
    for robust in (False, True):
        graph = _drifting_graph(truth, 0.0)
        graph.add_edge(Edge(0, len(truth) // 2, wrong, INFO, robust=robust))
        graph.optimize(iterations=20)
        errors[robust] = _max_position_error(graph, truth)
    assert errors[True] < 0.5 * errors[False]


@settings(max_examples=30, deadline=None)
@given(
    xi=st.tuples(st.floats(-5, 5), st.floats(-5, 5), st.floats(-3.1, 3.1)),
    xj=st.tuples(st.floats(-5, 5), st.floats(-5, 5), st.floats(-3.1, 3.1)),
    z=st.tuples(st.floats(-2, 2), st.floats(-2, 2), st.floats(-3.1, 3.1)),
)
def test_gradient_matches_finite_differences(
    xi: tuple[float, float, float], xj: tuple[float, float, float], z: tuple[float, float, float]
) -> None:
    graph = PoseGraph()
    graph.add_node(Pose2D(*xi))
    graph.add_node(Pose2D(*xj))
    graph.add_edge(Edge(0, 1, Pose2D(*z), INFO))
    x = graph.poses_array()
    _, grad, f0 = graph._linearise(x)
    eps = 1e-6
    for k in range(6):
        xp = x.copy().ravel()
        xp[k] += eps
        _, _, f1 = graph._linearise(xp.reshape(2, 3))
        # total = e^T I e, so d total / dx = 2 J^T I e = 2 * grad.
        assert (f1 - f0) / eps == pytest.approx(2.0 * grad[k], rel=1e-3, abs=1e-2)


def test_edges_must_join_existing_distinct_nodes() -> None:
    graph = PoseGraph()
    graph.add_node(Pose2D(0, 0, 0))
    with pytest.raises(ValueError, match="does not join"):
        graph.add_edge(Edge(0, 1, Pose2D(0, 0, 0), INFO))
    graph.add_node(Pose2D(1, 0, 0))
    with pytest.raises(ValueError, match="3x3"):
        graph.add_edge(Edge(0, 1, Pose2D(0, 0, 0), np.eye(2)))
