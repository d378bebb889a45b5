"""Global planner: optimal 8-connected grid search over a ``Costmap``, and path checks.

The search is the numba A* of ``mapping.planning.kernels`` (cost model of scikit-image's
``MCP_Geometric``; ``amr-console bench --only autonomy`` measures both, and the numba
kernel is the faster one here, so scikit-image is not a dependency).

``plan`` answers a ``Plan`` either way: a path, or ``path = None`` and a human ``reason``
("no path: goal in unknown space"). A start inside the lethal zone (the robot has been
pushed, or the map has just seen a wall close by) may leave it: lethal cells within
``escape_radius_m`` of the start are passable at ``escape_cost`` for that search.

``first_blocked`` checks a path against a newer costmap (replan when the map changed
under the path).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from mapping.planning import kernels
from mapping.planning.costmap import LAYER_NAMES, LETHAL, UNKNOWN, Costmap

PointArray = npt.NDArray[np.float64]
CellArray = npt.NDArray[np.int64]


@dataclass(frozen=True, eq=False)
class Plan:
    """A planned path: cells ``[n, 2]`` as (col, row) and world points ``[n, 2]`` (cell
    centres, start cell first, the exact goal point last); ``cost`` in cost-metres;
    ``length_m`` of the polyline. ``path`` is None when there is no path (see ``reason``)."""

    cells: CellArray | None
    path: PointArray | None
    cost: float
    length_m: float
    expanded: int
    reason: str | None = None

    @property
    def ok(self) -> bool:
        return self.path is not None


def polyline_length_m(points: npt.ArrayLike) -> float:
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if len(p) < 2:
        return 0.0
    return float(np.hypot(*np.diff(p, axis=0).T).sum())


def _no_path(reason: str, expanded: int = 0) -> Plan:
    return Plan(None, None, math.inf, math.inf, expanded, reason)


def _escape_costs(
    costmap: Costmap, col: int, row: int, radius_m: float, escape_cost: float
) -> npt.NDArray[np.float32]:
    cost = costmap.cost.copy()
    reach = math.ceil(radius_m / costmap.resolution_m)
    r0, r1 = max(0, row - reach), min(costmap.height, row + reach + 1)
    c0, c1 = max(0, col - reach), min(costmap.width, col + reach + 1)
    rr, cc = np.mgrid[r0:r1, c0:c1]
    disc = np.hypot(rr - row, cc - col) * costmap.resolution_m <= radius_m
    sub_layer = costmap.layer[r0:r1, c0:c1]
    sub = cost[r0:r1, c0:c1]
    sub[disc & (sub_layer == LETHAL)] = escape_cost
    return cost


def plan(
    costmap: Costmap,
    start_xy: tuple[float, float],
    goal_xy: tuple[float, float],
    *,
    escape_radius_m: float = 0.6,
    escape_cost: float = 50.0,
) -> Plan:
    """The cheapest path from ``start_xy`` to ``goal_xy`` (world metres)."""
    start = costmap.world_to_cell(*start_xy)
    goal = costmap.world_to_cell(*goal_xy)
    if goal is None:
        return _no_path("no path: goal outside the map")
    if start is None:
        return _no_path("no path: robot outside the map")
    gc, gr = goal
    sc, sr = start
    cost = costmap.cost
    layer = int(costmap.layer[gr, gc])
    if not math.isfinite(float(cost[gr, gc])):
        what = "in unknown space" if layer == UNKNOWN else f"in {LAYER_NAMES[layer]}"
        if layer == LETHAL:
            what = "too close to an obstacle"
        return _no_path(f"no path: goal {what}")
    if not math.isfinite(float(cost[sr, sc])):
        if int(costmap.layer[sr, sc]) != LETHAL:
            return _no_path(f"no path: robot in {costmap.layer_name(sc, sr)}")
        cost = _escape_costs(costmap, sc, sr, escape_radius_m, escape_cost)
    w = costmap.width
    n = costmap.height * w
    g = np.empty(n, dtype=np.float64)
    parent = np.empty(n, dtype=np.int64)
    expanded = int(kernels.grid_search(np.ascontiguousarray(cost), sr * w + sc, gr * w + gc, g, parent))
    goal_idx = gr * w + gc
    if not math.isfinite(g[goal_idx]):
        unknown_on_way = costmap.unknown.any() and cost is costmap.cost
        why = "no path: goal cut off by obstacles" + (" or unknown space" if unknown_on_way else "")
        return _no_path(why, expanded)
    cells = _trace(parent, goal_idx, w)
    pts = np.column_stack(
        (
            costmap.origin_x_m + (cells[:, 0] + 0.5) * costmap.resolution_m,
            costmap.origin_y_m + (cells[:, 1] + 0.5) * costmap.resolution_m,
        )
    )
    pts[0] = start_xy
    pts[-1] = goal_xy
    return Plan(cells, pts, float(g[goal_idx]) * costmap.resolution_m, polyline_length_m(pts), expanded)


def _trace(parent: npt.NDArray[np.int64], goal_idx: int, width: int) -> CellArray:
    out = [goal_idx]
    i = goal_idx
    while parent[i] >= 0:
        i = int(parent[i])
        out.append(i)
    idx = np.array(out[::-1], dtype=np.int64)
    return np.column_stack((idx % width, idx // width))


def cost_field(costmap: Costmap, start_xy: tuple[float, float]) -> npt.NDArray[np.float64] | None:
    """Dijkstra from ``start_xy`` over everything reachable: cost-metres per cell
    ``[height, width]`` (inf where unreachable); None when the start is off the map."""
    start = costmap.world_to_cell(*start_xy)
    if start is None:
        return None
    sc, sr = start
    cost = costmap.cost
    if not math.isfinite(float(cost[sr, sc])):
        if int(costmap.layer[sr, sc]) != LETHAL:
            return None
        cost = _escape_costs(costmap, sc, sr, 0.6, 50.0)
    w = costmap.width
    n = costmap.height * w
    g = np.empty(n, dtype=np.float64)
    parent = np.empty(n, dtype=np.int64)
    kernels.grid_search(np.ascontiguousarray(cost), sr * w + sc, -1, g, parent)
    return (g * costmap.resolution_m).reshape(costmap.height, w)


def first_blocked(costmap: Costmap, path_xy: npt.ArrayLike, from_index: int = 0) -> int | None:
    """Index of the first path point at or after ``from_index`` whose cell is impassable (or
    off the map) in ``costmap``; None when the rest of the path is still clear."""
    pts = np.asarray(path_xy, dtype=np.float64).reshape(-1, 2)[from_index:]
    if len(pts) == 0:
        return None
    cols = np.floor((pts[:, 0] - costmap.origin_x_m) / costmap.resolution_m).astype(np.int64)
    rows = np.floor((pts[:, 1] - costmap.origin_y_m) / costmap.resolution_m).astype(np.int64)
    inside = (cols >= 0) & (cols < costmap.width) & (rows >= 0) & (rows < costmap.height)
    bad = ~inside
    ok = np.nonzero(inside)[0]
    bad[ok] = ~np.isfinite(costmap.cost[rows[ok], cols[ok]])
    hits = np.nonzero(bad)[0]
    return None if hits.size == 0 else int(hits[0]) + from_index
