"""The global planner on hand-made grids, against an independent Dijkstra (scipy csgraph)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from mapping.planning.costmap import Costmap, CostmapConfig, build_costmap
from mapping.planning.planner import cost_field, first_blocked, nearest_passable, plan

RES = 0.1


def costmap_of(cost: np.ndarray) -> Costmap:
    """A costmap straight from a cost array (inf = impassable), all cells known free."""
    h, w = cost.shape
    layer = np.where(np.isfinite(cost), 0, 4).astype(np.uint8)
    known = np.ones((h, w), dtype=bool)
    return Costmap(cost.astype(np.float32), layer, known, ~known, RES, 0.0, 0.0)


def oracle(cost: np.ndarray, start: tuple[int, int], goal: tuple[int, int]) -> float:
    """Cheapest cost (cost-metres) with the documented model: mean of the two cell costs
    times the step length, 8-connected, no corner cutting past an impassable cell."""
    h, w = cost.shape
    rows, cols, vals = [], [], []
    ok = np.isfinite(cost)
    for r in range(h):
        for c in range(w):
            if not ok[r, c]:
                continue
            for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1), (0, -1), (-1, 0), (-1, -1), (-1, 1)):
                rr, cc = r + dr, c + dc
                if not (0 <= rr < h and 0 <= cc < w) or not ok[rr, cc]:
                    continue
                if dr and dc and not (ok[r, cc] and ok[rr, c]):
                    continue
                rows.append(r * w + c)
                cols.append(rr * w + cc)
                vals.append(0.5 * (cost[r, c] + cost[rr, cc]) * math.hypot(dr, dc))
    graph = coo_matrix((vals, (rows, cols)), shape=(h * w, h * w)).tocsr()
    d = dijkstra(graph, indices=start[1] * w + start[0])
    return float(d[goal[1] * w + goal[0]]) * RES


def centre(col: int, row: int) -> tuple[float, float]:
    return ((col + 0.5) * RES, (row + 0.5) * RES)


def test_straight_and_diagonal_shortest_paths_on_an_empty_grid() -> None:
    cm = costmap_of(np.ones((20, 30)))
    p = plan(cm, centre(2, 5), centre(22, 5))
    assert p.ok and p.cost == pytest.approx(2.0) and p.length_m == pytest.approx(2.0)
    assert (p.cells[:, 1] == 5).all()  # type: ignore[index]
    d = plan(cm, centre(0, 0), centre(10, 4))
    assert d.cost == pytest.approx((4 * math.sqrt(2) + 6) * RES)


def test_the_path_goes_round_a_wall_through_its_gap() -> None:
    cost = np.ones((20, 20))
    cost[10, :] = np.inf
    cost[10, 17] = 1.0  # the gap
    cm = costmap_of(cost)
    p = plan(cm, centre(2, 2), centre(2, 18))
    assert p.ok
    assert any(tuple(c) == (17, 10) for c in p.cells)  # type: ignore[union-attr]
    assert p.cost == pytest.approx(oracle(cost, (2, 2), (2, 18)))


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    density=st.floats(0.0, 0.35),
    coarse=st.booleans(),
)
def test_cost_is_optimal_on_random_grids(seed: int, density: float, coarse: bool) -> None:
    rng = np.random.default_rng(seed)
    cost = 1.0 + rng.uniform(0.0, 4.0, (14, 17))
    cost[rng.random((14, 17)) < density] = np.inf
    cost[1, 1] = cost[12, 15] = 1.0
    cm = costmap_of(cost)
    best = oracle(cost, (1, 1), (15, 12))
    # Coarse-to-fine on this small grid too (forced by the threshold): never worse than
    # optimal by much, never missing a path.
    p = plan(cm, centre(1, 1), centre(15, 12), coarse_factor=3 if coarse else 1, coarse_above_cells=0)
    if math.isinf(best):
        assert not p.ok and p.reason is not None and p.reason.startswith("no path")
        return
    assert p.ok
    if coarse:
        assert best - 1e-6 <= p.cost <= 1.25 * best + 1e-6
    else:
        assert p.cost == pytest.approx(best, rel=1e-6)
    # The path is 8-connected and only on passable cells.
    steps = np.abs(np.diff(p.cells, axis=0))  # type: ignore[arg-type]
    assert (steps.max(axis=1) == 1).all()
    assert np.isfinite(cost[p.cells[:, 1], p.cells[:, 0]]).all()  # type: ignore[index]
    field = cost_field(cm, centre(1, 1))
    assert field is not None and field[12, 15] == pytest.approx(best, rel=1e-6)


def test_no_path_through_inflated_obstacles() -> None:
    # A wall across the map with a 0.5 m door: narrower than twice the lethal radius
    # (0.3 m) plus a cell, so the robot's centre cannot pass; a 1.0 m door it can.
    for door_m, passable in ((0.5, False), (1.0, True)):
        occ = np.zeros((40, 40), dtype=np.int8)
        occ[20, :] = 100
        lo = 20 - round(door_m / RES / 2)
        occ[20, lo : lo + round(door_m / RES)] = 0
        cm = build_costmap(occ, RES, 0.0, 0.0, CostmapConfig())
        p = plan(cm, centre(20, 5), centre(20, 35))
        assert p.ok is passable, door_m
        if not passable:
            assert p.reason == "no path: goal cut off by obstacles"
        else:
            dist = np.hypot(*(p.cells - [[lo - 1, 20]]).T)  # type: ignore[operator]
            assert dist.min() * RES > 0.3  # clear of the door post


def test_keepouts_are_respected() -> None:
    occ = np.zeros((30, 30), dtype=np.int8)
    ko = np.zeros((30, 30), dtype=bool)
    ko[10:20, 0:25] = True  # a band the direct path would cross; open on the right
    cm = build_costmap(occ, RES, 0.0, 0.0, keepout=ko)
    p = plan(cm, centre(5, 5), centre(5, 25))
    assert p.ok
    assert not ko[p.cells[:, 1], p.cells[:, 0]].any()  # type: ignore[index]
    assert p.cells[:, 0].max() >= 25  # type: ignore[index]
    blocked = plan(cm, centre(5, 5), centre(5, 15))
    assert blocked.reason == "no path: goal in a keep-out zone"


def test_reasons_for_goals_that_cannot_be_planned() -> None:
    occ = np.zeros((30, 30), dtype=np.int8)
    occ[:, 20:] = -1
    occ[5, 5] = 100
    cm = build_costmap(occ, RES, 0.0, 0.0, CostmapConfig(unknown="forbidden"))
    assert plan(cm, centre(10, 10), centre(25, 10)).reason == "no path: goal in unknown space"
    assert plan(cm, centre(10, 10), centre(5, 6)).reason == "no path: goal too close to an obstacle"
    assert plan(cm, centre(10, 10), centre(5, 5)).reason == "no path: goal in an obstacle"
    assert plan(cm, centre(10, 10), (-1.0, 0.5)).reason == "no path: goal outside the map"
    # Unknown allowed at a cost: the same goal is planned, through unknown space.
    cm2 = build_costmap(occ, RES, 0.0, 0.0, CostmapConfig(unknown="cost"))
    assert plan(cm2, centre(10, 10), centre(25, 10)).ok


def test_a_robot_inside_the_lethal_zone_can_drive_out() -> None:
    occ = np.zeros((30, 30), dtype=np.int8)
    occ[10, 10] = 100
    cm = build_costmap(occ, RES, 0.0, 0.0)
    p = plan(cm, centre(12, 10), centre(25, 25))
    assert p.ok
    assert np.isfinite(cm.cost[p.cells[-1, 1], p.cells[-1, 0]])  # type: ignore[index]


def test_first_blocked_finds_where_a_new_map_cuts_the_path() -> None:
    cm = costmap_of(np.ones((10, 30)))
    p = plan(cm, centre(0, 5), centre(29, 5))
    assert first_blocked(cm, p.path) is None  # type: ignore[arg-type]
    cost = np.ones((10, 30))
    cost[:, 15] = np.inf
    newer = costmap_of(cost)
    i = first_blocked(newer, p.path)  # type: ignore[arg-type]
    assert i is not None and p.cells[i, 0] == 15  # type: ignore[index]
    assert first_blocked(newer, p.path, from_index=i + 1) is None  # type: ignore[arg-type]
    assert first_blocked(newer, [[-5.0, 0.0]]) == 0  # off the map counts as blocked


def test_nearest_passable() -> None:
    cost = np.ones((10, 10))
    cost[4:7, 4:7] = np.inf
    cm = costmap_of(cost)
    assert nearest_passable(cm, centre(5, 5), 0.15) is None
    x, y = nearest_passable(cm, centre(5, 4), 0.5)  # type: ignore[misc]
    assert (x, y) == pytest.approx(centre(5, 3))
