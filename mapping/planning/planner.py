"""Global planner: optimal 8-connected grid search over a ``Costmap``, and path checks.

The search is the numba A* of ``mapping.planning.kernels`` (cost model of scikit-image's
``MCP_Geometric``; ``amr-console bench --only autonomy`` measures both, and the numba
kernel is the faster one here, so scikit-image is not a dependency).

``plan`` answers a ``Plan`` either way: a path, or ``path = None`` and a human ``reason``
("no path: goal in unknown space"). A start inside the lethal zone (the map has just seen
a wall close by) or in unknown space (the cells under the robot, before the laser has seen
them) may leave it: such cells within ``escape_radius_m`` of the start are passable at
``escape_cost`` for that search.

``first_blocked`` checks a path against a newer costmap (replan when the map changed
under the path).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy import ndimage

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
    costmap: Costmap,
    col: int,
    row: int,
    radius_m: float,
    escape_cost: float,
    base: npt.NDArray[np.float32] | None = None,
) -> npt.NDArray[np.float32]:
    """A copy of ``base`` (default: the costmap's costs) where the lethal and unknown cells
    within ``radius_m`` of (col, row) are passable: at their own cost when they have a
    finite one in the costmap, else at ``escape_cost``."""
    cost = (costmap.cost if base is None else base).copy()
    reach = math.ceil(radius_m / costmap.resolution_m)
    r0, r1 = max(0, row - reach), min(costmap.height, row + reach + 1)
    c0, c1 = max(0, col - reach), min(costmap.width, col + reach + 1)
    rr, cc = np.mgrid[r0:r1, c0:c1]
    disc = np.hypot(rr - row, cc - col) * costmap.resolution_m <= radius_m
    sub_layer = costmap.layer[r0:r1, c0:c1]
    own = costmap.cost[r0:r1, c0:c1]
    sub = cost[r0:r1, c0:c1]
    pick = disc & ((sub_layer == LETHAL) | (sub_layer == UNKNOWN))
    sub[pick] = np.where(np.isfinite(own[pick]), own[pick], np.float32(escape_cost))
    return cost


def plan(
    costmap: Costmap,
    start_xy: tuple[float, float],
    goal_xy: tuple[float, float],
    *,
    escape_radius_m: float = 0.6,
    escape_cost: float = 50.0,
    coarse_factor: int = 4,
    coarse_above_cells: int = 1_000_000,
    corridor_m: float = 1.5,
) -> Plan:
    """The cheapest path from ``start_xy`` to ``goal_xy`` (world metres).

    On maps of more than ``coarse_above_cells`` cells the search is coarse-to-fine: an
    optimal path on the ``coarse_factor``-times coarser grid of block minima, then the fine
    A* inside a ``corridor_m`` band around it (near-optimal; a fine search that fails in the
    band falls back to the whole map, so no path is ever missed). ``coarse_factor=1``
    always searches the whole fine grid (optimal).
    """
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
        if int(costmap.layer[sr, sc]) not in _ESCAPABLE:
            return _no_path(f"no path: robot in {costmap.layer_name(sc, sr)}")
        cost = _escape_costs(costmap, sc, sr, escape_radius_m, escape_cost)
    w = costmap.width
    goal_idx = gr * w + gc
    start_idx = sr * w + sc
    expanded = 0
    found = None
    if coarse_factor > 1 and cost.size > coarse_above_cells:
        band, expanded = _coarse_band(cost, sc, sr, gc, gr, coarse_factor, corridor_m / costmap.resolution_m)
        if band is None:
            return _no_path(_cut_off(costmap, cost), expanded)
        g, parent, n_exp = _search(cost, start_idx, goal_idx, band)
        expanded += n_exp
        if math.isfinite(g[goal_idx]):
            found = g, parent
    if found is None:
        g, parent, n_exp = _search(cost, start_idx, goal_idx, _NO_BAND)
        expanded += n_exp
        if not math.isfinite(g[goal_idx]):
            return _no_path(_cut_off(costmap, cost), expanded)
        found = g, parent
    g, parent = found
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


_NO_BAND = np.ones((1, 1), dtype=np.uint8)
#: Layers a robot may find itself in and drive out of (see ``plan``).
_ESCAPABLE = (LETHAL, UNKNOWN)


def _cut_off(costmap: Costmap, cost: npt.NDArray[np.float32]) -> str:
    unknown = costmap.unknown
    unknown_on_way = bool(unknown.any()) and not bool(np.isfinite(cost[unknown]).all())
    return "no path: goal cut off by obstacles" + (" or unknown space" if unknown_on_way else "")


def _search(
    cost: npt.NDArray[np.float32],
    start_idx: int,
    goal_idx: int,
    band: npt.NDArray[np.uint8],
    max_g: float = math.inf,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.int32], int]:
    """(g, parent, expanded); ``expanded`` is negative when ``max_g`` cut the search."""
    n = cost.size
    g = np.empty(n, dtype=np.float64)
    parent = np.empty(n, dtype=np.int32)
    expanded = int(
        kernels.grid_search(np.ascontiguousarray(cost), start_idx, goal_idx, g, parent, band, max_g)
    )
    return g, parent, expanded


def _coarse_band(
    cost: npt.NDArray[np.float32], sc: int, sr: int, gc: int, gr: int, k: int, corridor_cells: float
) -> tuple[npt.NDArray[np.uint8] | None, int]:
    """The fine cells within ``corridor_cells`` of the optimal path on the k-times coarser
    grid of block minima, or None when even that grid has no path (then the fine grid has
    none either: every fine path maps to an 8-connected chain of passable blocks)."""
    coarse = kernels.block_min(np.ascontiguousarray(cost), k)
    ch, cw = coarse.shape
    g, parent, expanded = _search(coarse, (sr // k) * cw + sc // k, (gr // k) * cw + gc // k, _NO_BAND)
    goal_idx = (gr // k) * cw + gc // k
    if not math.isfinite(g[goal_idx]):
        return None, expanded
    cells = _trace(parent, goal_idx, cw)
    mask = np.zeros((ch, cw), dtype=np.bool_)
    mask[cells[:, 1], cells[:, 0]] = True
    reach = max(1, math.ceil(corridor_cells / k))
    mask = ndimage.binary_dilation(mask, structure=np.ones((3, 3), dtype=bool), iterations=reach)
    h, w = cost.shape
    fine = np.repeat(np.repeat(mask, k, axis=0), k, axis=1)[:h, :w]
    return np.ascontiguousarray(fine, dtype=np.uint8), expanded


def _trace(parent: npt.NDArray[np.int32], goal_idx: int, width: int) -> CellArray:
    out = [goal_idx]
    i = goal_idx
    while parent[i] >= 0:
        i = int(parent[i])
        out.append(i)
    idx = np.array(out[::-1], dtype=np.int64)
    return np.column_stack((idx % width, idx // width))


def cost_field(
    costmap: Costmap,
    start_xy: tuple[float, float],
    *,
    max_cost_m: float = math.inf,
    known_only: bool = False,
) -> npt.NDArray[np.float64] | None:
    """Dijkstra from ``start_xy``: cost-metres per cell ``[height, width]``, inf where
    unreachable (or beyond ``max_cost_m``); None when the start is off the map or stuck.
    ``known_only`` keeps the search out of unknown cells (frontier ranking: frontiers are
    reached through known space, and flooding unknown space costs time)."""
    return capped_cost_field(costmap, start_xy, max_cost_m, known_only)[0]


def capped_cost_field(
    costmap: Costmap, start_xy: tuple[float, float], max_cost_m: float, known_only: bool
) -> tuple[npt.NDArray[np.float64] | None, bool]:
    """(field, capped): ``capped`` when ``max_cost_m`` cut the search short."""
    start = costmap.world_to_cell(*start_xy)
    if start is None:
        return None, False
    sc, sr = start
    cost = costmap.cost
    if not math.isfinite(float(cost[sr, sc])) and int(costmap.layer[sr, sc]) not in _ESCAPABLE:
        return None, False
    base = None
    if known_only:
        base = cost.copy()
        base[costmap.unknown] = np.inf
    if known_only or not math.isfinite(float(cost[sr, sc])):
        # The cells round the robot may not have been seen yet (the laser is ahead of them).
        cost = _escape_costs(costmap, sc, sr, 0.6, 50.0, base)
    w = costmap.width
    g, _, expanded = _search(cost, sr * w + sc, -1, _NO_BAND, max_cost_m / costmap.resolution_m)
    return (g * costmap.resolution_m).reshape(costmap.height, w), expanded < 0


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


def nearest_passable(
    costmap: Costmap, xy: tuple[float, float], radius_m: float
) -> tuple[float, float] | None:
    """Centre of the passable cell nearest to ``xy`` within ``radius_m``, or None."""
    res = costmap.resolution_m
    reach = math.ceil(radius_m / res)
    gx = (xy[0] - costmap.origin_x_m) / res - 0.5
    gy = (xy[1] - costmap.origin_y_m) / res - 0.5
    c, r = round(gx), round(gy)
    r0, r1 = max(0, r - reach), min(costmap.height, r + reach + 1)
    c0, c1 = max(0, c - reach), min(costmap.width, c + reach + 1)
    if r0 >= r1 or c0 >= c1:
        return None
    rr, cc = np.mgrid[r0:r1, c0:c1]
    d = np.hypot(rr - gy, cc - gx) * res
    ok = np.isfinite(costmap.cost[r0:r1, c0:c1]) & (d <= radius_m)
    if not ok.any():
        return None
    d = np.where(ok, d, np.inf)
    k = int(np.argmin(d))
    return costmap.cell_to_world(int(cc.ravel()[k]), int(rr.ravel()[k]))
