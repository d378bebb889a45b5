"""Frontier detection and the exploration policy.

A frontier cell is a known-free cell with an unknown 4-neighbour (Yamauchi's frontier).
Frontier cells are clustered 8-connected; clusters smaller than ``min_cells`` are noise
(a single unknown cell between beams). A cluster is reachable when the robot's cost field
(Dijkstra over the costmap) is finite on one of its cells; its goal is that cheapest cell,
and clusters are ranked by that path cost.

``choose_frontier`` is the exploration policy: the cheapest reachable frontier, discounted
by its size (a wide opening is worth a longer drive), skipping goals that failed before.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy import ndimage

from mapping.planning.costmap import Costmap
from mapping.planning.planner import capped_cost_field

BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True, eq=False)
class Frontier:
    """A frontier cluster: its cells ``[n, 2]`` as (col, row), centroid (m), size, the goal
    point (its cheapest reachable cell, m) and the path cost to it (cost-metres; inf when
    unreachable)."""

    cells: npt.NDArray[np.int64]
    centroid_xy: tuple[float, float]
    size: int
    goal_xy: tuple[float, float]
    path_cost: float

    @property
    def reachable(self) -> bool:
        return math.isfinite(self.path_cost)


def frontier_mask(free: BoolArray, unknown: BoolArray) -> BoolArray:
    """Known-free cells with at least one unknown 4-neighbour (cells off the map do not count)."""
    near = np.zeros_like(unknown)
    near[1:, :] |= unknown[:-1, :]
    near[:-1, :] |= unknown[1:, :]
    near[:, 1:] |= unknown[:, :-1]
    near[:, :-1] |= unknown[:, 1:]
    out: BoolArray = free & near
    return out


def find_frontiers(
    costmap: Costmap,
    robot_xy: tuple[float, float] | None = None,
    *,
    min_cells: int = 3,
    field: npt.NDArray[np.float64] | None = None,
    first_cap_m: float = 16.0,
) -> list[Frontier]:
    """Frontier clusters of the costmap's grid, reachable ones first, by path cost.

    ``robot_xy`` (or a precomputed ``field`` from ``planner.cost_field``) gives the path
    costs; without either every cluster is unreachable (inf) and order is by size. With
    ``robot_xy`` the search through known space is capped at ``first_cap_m`` cost-metres
    and the cap doubled until a frontier is reached or the known space is exhausted, so
    on a large map only the near part is searched; frontiers beyond the cap that found
    one count as unreachable for this ranking.
    """
    mask = frontier_mask(costmap.free, costmap.unknown)
    labels, n = ndimage.label(mask, structure=np.ones((3, 3), dtype=bool))
    if n == 0:
        return []
    if field is None and robot_xy is not None:
        cap = first_cap_m
        while True:
            field, capped = capped_cost_field(costmap, robot_xy, cap, True)
            if field is None or not capped or np.isfinite(field[mask]).any():
                break
            cap *= 2.0
    rows, cols = np.nonzero(labels)
    lab = labels[rows, cols]
    order = np.argsort(lab, kind="stable")
    rows, cols, lab = rows[order], cols[order], lab[order]
    bounds = np.searchsorted(lab, np.arange(1, n + 2))
    res, ox, oy = costmap.resolution_m, costmap.origin_x_m, costmap.origin_y_m
    out: list[Frontier] = []
    for k in range(n):
        r = rows[bounds[k] : bounds[k + 1]]
        c = cols[bounds[k] : bounds[k + 1]]
        if r.size < min_cells:
            continue
        centroid = (ox + (float(c.mean()) + 0.5) * res, oy + (float(r.mean()) + 0.5) * res)
        cost = math.inf
        goal = centroid
        if field is not None:
            g = field[r, c]
            best = int(np.argmin(g))
            if math.isfinite(float(g[best])):
                cost = float(g[best])
                goal = (ox + (int(c[best]) + 0.5) * res, oy + (int(r[best]) + 0.5) * res)
        out.append(Frontier(np.column_stack((c, r)).astype(np.int64), centroid, int(r.size), goal, cost))
    out.sort(key=lambda f: (f.path_cost, -f.size))
    return out


def choose_frontier(
    frontiers: Iterable[Frontier],
    *,
    avoid_xy: Iterable[tuple[float, float]] = (),
    avoid_radius_m: float = 0.5,
    size_weight_m: float = 0.05,
) -> Frontier | None:
    """The exploration policy: the reachable frontier with the lowest ``path_cost -
    size_weight_m * size``, excluding goals within ``avoid_radius_m`` of a point in
    ``avoid_xy`` (frontiers that could not be reached before); None when none is left."""
    avoid = list(avoid_xy)
    best: Frontier | None = None
    best_score = math.inf
    for f in frontiers:
        if not f.reachable:
            continue
        if any(math.hypot(f.goal_xy[0] - ax, f.goal_xy[1] - ay) <= avoid_radius_m for ax, ay in avoid):
            continue
        score = f.path_cost - size_weight_m * f.size
        if score < best_score:
            best, best_score = f, score
    return best
