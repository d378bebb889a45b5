"""Branch-and-bound whole-window search on hand-made grids with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mapping.scanmatch.global_search import BranchAndBoundGrid, angular_step_rad, grid_scores
from mapping.types import FloatArray, Pose2D
from tests.mapping.scanmatch.world import Segments, room_world, scan_points

RES_M = 0.05


def rasterise(
    segments: Segments, resolution_m: float, origin_m: tuple[float, float], shape: tuple[int, int]
) -> FloatArray:
    """A probability grid: 0.9 on the segments' cells, 0.2 (free) elsewhere."""
    grid = np.full(shape, 0.2)
    for x0, y0, x1, y1 in segments:
        n = max(2, math.ceil(math.hypot(x1 - x0, y1 - y0) / (0.25 * resolution_m)))
        t = np.linspace(0.0, 1.0, n)
        c = np.floor((x0 + t * (x1 - x0) - origin_m[0]) / resolution_m).astype(int)
        r = np.floor((y0 + t * (y1 - y0) - origin_m[1]) / resolution_m).astype(int)
        ok = (c >= 0) & (c < shape[1]) & (r >= 0) & (r < shape[0])
        grid[r[ok], c[ok]] = 0.9
    return grid


def _room_grid() -> BranchAndBoundGrid:
    origin = (-1.0, -1.0)
    return BranchAndBoundGrid(rasterise(room_world(), RES_M, origin, (200, 240)), RES_M, origin)


def _close(a: Pose2D, b: Pose2D, xy_m: float, theta_rad: float) -> bool:
    turn = abs(math.remainder(a.theta_rad - b.theta_rad, 2.0 * math.pi))
    return math.hypot(a.x_m - b.x_m, a.y_m - b.y_m) <= xy_m and turn <= theta_rad


@pytest.mark.parametrize(
    "truth",
    [Pose2D(2.0, 6.5, math.radians(130.0)), Pose2D(8.7, 1.3, math.radians(-100.0)), Pose2D(4.5, 3.1, 3.0)],
)
def test_whole_grid_search_finds_the_pose_at_any_heading(truth: Pose2D) -> None:
    bb = _room_grid()
    points = scan_points(
        room_world(),
        truth,
        n_beams=181,
        fov_rad=math.radians(270),
        noise_m=0.01,
        rng=np.random.default_rng(3),
    )
    found = bb.search(points)
    assert found is not None
    # One cell and one heading step (plus the scan noise) from the truth.
    step = angular_step_rad(float(np.hypot(points[:, 0], points[:, 1]).max()), RES_M)
    assert _close(found.pose, truth, 1.5 * RES_M, 1.5 * step)
    assert found.score > 0.6
    # The room has no symmetry: nothing in another basin fits nearly as well.
    assert found.runner_up is not None
    r, p = found.runner_up, found.pose
    assert (
        max(abs(r.x_m - p.x_m), abs(r.y_m - p.y_m)) >= 1.0 - 1e-9
        or abs(math.remainder(r.theta_rad - p.theta_rad, 2 * math.pi)) >= math.radians(20.0) - 1e-9
    )
    # (measured 0.12-0.23: the outer walls alone fit a rotated copy of the room.)
    assert found.uniqueness > 0.08


def test_search_in_a_window_and_a_bad_window_prior() -> None:
    bb = _room_grid()
    truth = Pose2D(6.8, 5.2, -0.4)
    points = scan_points(room_world(), truth, n_beams=181, fov_rad=math.radians(270))
    # A window that holds the truth finds it; one that does not, does not.
    near = bb.search(points, Pose2D(7.5, 4.6, 0.2), 1.0, math.radians(45.0))
    assert near is not None and _close(near.pose, truth, 1.5 * RES_M, 0.02)
    far = bb.search(points, Pose2D(2.0, 2.0, 0.0), 0.5, math.radians(10.0))
    assert far is None or far.score < 0.5 * near.score


def test_a_row_of_identical_rooms_gives_a_runner_up_one_room_away() -> None:
    period = 3.0
    segs: list[tuple[float, float, float, float]] = [(0.0, 0.0, 15.0, 0.0)]
    for i in range(5):
        a = i * period
        segs += [(a + 0.3, 2.0, a + 0.3, 4.0), (a + 0.3, 4.0, a + 2.7, 4.0), (a + 2.7, 4.0, a + 2.7, 2.0)]
        segs += [(a, 2.0, a + 0.3, 2.0), (a + 2.7, 2.0, a + period, 2.0), (a + 0.6, 3.4, a + 0.9, 3.7)]
    world = np.asarray(segs)
    origin = (-1.0, -1.0)
    bb = BranchAndBoundGrid(rasterise(world, RES_M, origin, (120, 360)), RES_M, origin)
    truth = Pose2D(7.5, 1.0, math.pi / 2)
    points = scan_points(world, truth, n_beams=181, max_range_m=3.5)
    found = bb.search(points, basin_xy_m=1.0)
    assert found is not None and found.runner_up is not None
    # Both the winner and the runner-up sit in one of the rooms, a whole number of periods
    # apart, and score the same: the search cannot tell them apart, and says so.
    for p in (found.pose, found.runner_up):
        k = (p.x_m - truth.x_m) / period
        assert abs(k - round(k)) * period < 2 * RES_M
        assert abs(p.y_m - truth.y_m) < 2 * RES_M
    assert abs(found.runner_up.x_m - found.pose.x_m) > 2.5
    assert found.uniqueness < 0.05


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), levels=st.integers(2, 6))
def test_branch_and_bound_is_exact_against_exhaustive_search(seed: int, levels: int) -> None:
    # levels=1 scores every candidate at full resolution (no bounds): the reference.
    rng = np.random.default_rng(seed)
    values = rng.random((40, 50)) ** 3
    pts = rng.uniform(-0.6, 0.6, (int(rng.integers(1, 30)), 2))
    centre = Pose2D(1.2, 1.0, float(rng.uniform(-3, 3)))
    exact = BranchAndBoundGrid(values, 0.05, (0.0, 0.0), kind="score", levels=1)
    fast = BranchAndBoundGrid(values, 0.05, (0.0, 0.0), kind="score", levels=levels)
    a = exact.search(pts, centre, 0.7, 0.5, basin_xy_m=0.3, basin_theta_rad=0.2)
    b = fast.search(pts, centre, 0.7, 0.5, basin_xy_m=0.3, basin_theta_rad=0.2)
    assert a is not None and b is not None
    assert b.score == a.score
    assert b.runner_up_score == a.runner_up_score
    # The reported score is the grid's own score at the reported pose.
    assert fast.mean_score(b.pose, pts) == pytest.approx(b.score, abs=1e-9)


def test_bounds_prune_most_candidates_on_a_real_map() -> None:
    truth = Pose2D(2.0, 6.5, math.radians(130.0))
    points = scan_points(room_world(), truth, n_beams=181, fov_rad=math.radians(270))
    origin = (-1.0, -1.0)
    values = rasterise(room_world(), RES_M, origin, (200, 240))
    exhaustive = BranchAndBoundGrid(values, RES_M, origin, levels=1).search(points, truth, 1.0, 0.3)
    pruned = BranchAndBoundGrid(values, RES_M, origin, levels=6).search(points, truth, 1.0, 0.3)
    assert exhaustive is not None and pruned is not None
    assert pruned.pose == exhaustive.pose and pruned.score == exhaustive.score
    assert pruned.candidates_scored < 0.2 * exhaustive.candidates_scored


def test_log_odds_and_probability_grids_give_the_same_scores() -> None:
    origin = (-1.0, -1.0)
    prob = rasterise(room_world(), RES_M, origin, (200, 240))
    log_odds = np.log(prob / (1.0 - prob))
    np.testing.assert_allclose(
        grid_scores(prob, RES_M), grid_scores(log_odds, RES_M, kind="log_odds"), atol=1e-12
    )
    # Unknown (0.5 / log-odds 0) and free cells score nothing; walls score 1.
    s = grid_scores(np.array([[0.5, 0.2], [0.9, 0.5]]), RES_M, sigma_m=0.001)
    np.testing.assert_array_equal(s, [[0.0, 0.0], [1.0, 0.0]])


def test_min_score_and_empty_scans_give_none() -> None:
    bb = _room_grid()
    assert bb.search(np.zeros((0, 2))) is None
    points = scan_points(room_world(), Pose2D(5.0, 5.0, 0.0), n_beams=91)
    assert bb.search(points, min_score=1.01) is None
    found = bb.search(points, runner_up=False)
    assert found is not None and found.runner_up is None and found.runner_up_score == 0.0


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"values": np.zeros(5), "resolution_m": 0.05}, "2-D"),
        ({"values": np.zeros((4, 4)), "resolution_m": 0.0}, "resolution_m"),
        ({"values": np.zeros((4, 4)), "resolution_m": 0.05, "levels": 0}, "levels"),
        ({"values": np.zeros((4, 4)), "resolution_m": 0.05, "kind": "odds"}, "kind"),
    ],
)
def test_bad_grids_are_refused_with_a_reason(kwargs: dict[str, object], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        BranchAndBoundGrid(origin_m=(0.0, 0.0), **kwargs)  # type: ignore[arg-type]


def test_bad_windows_are_refused_with_a_reason() -> None:
    bb = _room_grid()
    pts = np.ones((5, 2))
    with pytest.raises(ValueError, match="window_xy_m"):
        bb.search(pts, Pose2D(1.0, 1.0, 0.0))
    with pytest.raises(ValueError, match="window_xy_m"):
        bb.search(pts, Pose2D(1.0, 1.0, 0.0), -1.0)
    with pytest.raises(ValueError, match="basin_xy_m"):
        bb.search(pts, basin_xy_m=float("nan"))
