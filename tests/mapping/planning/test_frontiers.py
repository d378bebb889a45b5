"""Frontier detection and the exploration policy on hand-made grids."""

from __future__ import annotations

import math

import numpy as np

from mapping.planning.costmap import CostmapConfig, build_costmap
from mapping.planning.frontiers import choose_frontier, find_frontiers, frontier_mask

RES = 0.1


def test_frontier_cells_are_free_cells_next_to_unknown() -> None:
    occ = np.array(
        [
            [0, 0, 0, -1],
            [0, 100, 0, -1],
            [0, 0, 0, 0],
            [-1, 0, 50, 0],
        ],
        dtype=np.int8,
    )
    free = (occ >= 0) & (occ <= 20)
    unknown = occ < 0
    expected = np.array(
        [
            [0, 0, 1, 0],
            [0, 0, 1, 0],
            [1, 0, 0, 1],  # (2, 3) touches the unknown above it
            [0, 1, 0, 0],  # diagonal neighbours do not count; 50 is not free
        ],
        dtype=bool,
    )
    assert np.array_equal(frontier_mask(free, unknown), expected)


def two_rooms() -> np.ndarray:
    """A 6 m x 3 m known room on the left with an opening to unknown on its right, and a
    sealed pocket (known free, walled off from the robot) touching unknown at the bottom."""
    occ = np.full((30, 80), -1, dtype=np.int8)
    occ[0:30, 0:40] = 0
    occ[0, 0:40] = occ[29, 0:40] = 100
    occ[:, 0] = 100
    occ[0:30, 39] = 100
    occ[10:20, 39] = 0  # a 1 m opening to the unknown on the right: frontier at x = 3.9 m
    # The sealed pocket: inside the room's walls, free cells, unknown below them.
    occ[1:8, 5:15] = 100
    occ[2:6, 7:13] = 0
    occ[2, 7:13] = -1
    return occ


def test_reachable_frontiers_rank_first_and_the_sealed_one_is_unreachable() -> None:
    cm = build_costmap(two_rooms(), RES, 0.0, 0.0)
    fronts = find_frontiers(cm, (2.0, 1.5))
    assert len(fronts) == 2
    near, sealed = fronts
    assert near.reachable and not sealed.reachable
    assert near.size == 10 and 3.8 <= near.goal_xy[0] <= 4.0
    assert math.isclose(near.centroid_xy[1], 1.5, abs_tol=0.06)
    assert choose_frontier(fronts) is near
    assert choose_frontier(fronts, avoid_xy=[near.goal_xy]) is None


def test_small_clusters_are_noise_and_nearer_frontiers_win() -> None:
    occ = np.zeros((20, 60), dtype=np.int8)
    occ[10, 5] = -1  # a single unknown cell: 4 frontier cells round it, but 4 < min_cells
    occ[0:20, 59] = -1  # a far frontier along the right edge
    occ[0:20, 0] = -1  # a near one along the left edge
    cm = build_costmap(occ, RES, 0.0, 0.0)
    fronts = find_frontiers(cm, (1.0, 1.0), min_cells=5)
    assert [f.size for f in fronts] == [20, 20]
    assert fronts[0].centroid_xy[0] < fronts[1].centroid_xy[0]
    assert fronts[0].path_cost < fronts[1].path_cost
    with_noise = find_frontiers(cm, (1.0, 1.0), min_cells=1)
    assert len(with_noise) == 3


def test_the_capped_search_widens_until_it_reaches_a_frontier() -> None:
    occ = np.zeros((10, 300), dtype=np.int8)
    occ[:, 299] = -1  # the only frontier, 29 m away along a corridor
    cm = build_costmap(occ, RES, 0.0, 0.0)
    fronts = find_frontiers(cm, (0.5, 0.5), first_cap_m=2.0)
    assert len(fronts) == 1 and fronts[0].reachable
    assert 28.0 < fronts[0].path_cost < 30.0


def test_without_a_robot_position_nothing_is_reachable() -> None:
    cm = build_costmap(two_rooms(), RES, 0.0, 0.0)
    fronts = find_frontiers(cm)
    assert fronts and not any(f.reachable for f in fronts)
    assert choose_frontier(fronts) is None
    assert find_frontiers(build_costmap(np.zeros((5, 5), dtype=np.int8), RES, 0, 0), (0.2, 0.2)) == []


def test_a_robot_standing_on_unseen_cells_still_reaches_the_frontiers() -> None:
    # The laser is ahead of the robot: the cells under and behind it are still unknown.
    occ = np.zeros((30, 60), dtype=np.int8)
    occ[:, 40:] = -1
    occ[10:20, 0:14] = -1  # round the robot at (1.0, 1.5)
    cm = build_costmap(occ, RES, 0.0, 0.0, CostmapConfig(unknown="forbidden"))
    near, far = find_frontiers(cm, (1.0, 1.5))
    assert near.reachable and near.size == 38  # the ring round its own blind spot
    # The capped search stopped once it had a frontier; an uncapped one reaches both.
    assert not far.reachable
    assert all(f.reachable for f in find_frontiers(cm, (1.0, 1.5), first_cap_m=1000.0))
