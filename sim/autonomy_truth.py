"""Ground truth of the autonomy runs: the true world as a costmap, goal sampling, the
reachable free area and how much of it a mapper's grid knows (``sim.autonomy_eval``)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy import ndimage

from mapping.mapper import Mapper
from mapping.planning.costmap import Costmap, CostmapConfig, build_costmap, obstacle_distance_m
from mapping.planning.planner import cost_field
from mapping.types import Pose2D
from sim.world import World


def world_costmap(world: World, config: CostmapConfig | None = None) -> Costmap:
    """The true world as a fully known costmap (walls = occupancy 100)."""
    occ = np.where(world.occupied, 100, 0).astype(np.int8)
    return build_costmap(occ, world.resolution_m, world.origin_x_m, world.origin_y_m, config)


def shortest_costmap(world: World, config: CostmapConfig) -> Costmap:
    """Lethal footprint inflation only, every other cell cost 1: plan lengths are shortest
    8-connected grid paths for the robot's centre."""
    return world_costmap(world, CostmapConfig(**{**_fields(config), "inflation_weight": 0.0}))


def _fields(cfg: CostmapConfig) -> dict[str, Any]:
    return {k: getattr(cfg, k) for k in cfg.__dataclass_fields__}


def sample_goals(
    world: World, start: Pose2D, n: int, rng: np.random.Generator, config: CostmapConfig
) -> list[Pose2D]:
    """``n`` goal poses (world frame): cell centres at least the circumscribed radius plus
    0.1 m from every wall (room to turn on the spot), reachable from ``start``, random
    headings."""
    cm = world_costmap(world, config)
    field_m = cost_field(cm, (start.x_m, start.y_m))
    if field_m is None:
        raise ValueError("the start pose is outside the world")
    clearance = config.circumscribed_radius_m + 0.1
    dist = obstacle_distance_m(world.occupied, world.resolution_m, clearance + world.resolution_m)
    ok = np.isfinite(field_m) & (dist > clearance)
    rows, cols = np.nonzero(ok)
    if rows.size == 0:
        raise ValueError("no reachable goal cell with room to turn")
    pick = rng.choice(rows.size, size=n, replace=rows.size < n)
    out = []
    for k in pick:
        x, y = world.cell_to_world(int(cols[k]), int(rows[k]))
        out.append(Pose2D(x, y, float(rng.uniform(-math.pi, math.pi))))
    return out


def reachable_free(world: World, start: Pose2D) -> npt.NDArray[np.bool_]:
    """Free world cells 8-connected to the start cell."""
    labels, _ = ndimage.label(~world.occupied, structure=np.ones((3, 3), dtype=bool))
    cell = world.world_to_cell(start.x_m, start.y_m)
    if cell is None:
        raise ValueError("the start pose is outside the world")
    out: npt.NDArray[np.bool_] = labels == labels[cell[1], cell[0]]
    return out


def explored_share(
    mapper: Mapper, reachable: npt.NDArray[np.bool_], world: World, start_inv: Pose2D
) -> float:
    """Share of the world's reachable free cells whose map cell is known and not occupied."""
    rows, cols = np.nonzero(reachable)
    if rows.size == 0:
        return math.nan
    wx = world.origin_x_m + (cols + 0.5) * world.resolution_m
    wy = world.origin_y_m + (rows + 0.5) * world.resolution_m
    c, s = math.cos(start_inv.theta_rad), math.sin(start_inv.theta_rad)
    mx = start_inv.x_m + c * wx - s * wy
    my = start_inv.y_m + s * wx + c * wy
    grid = mapper.grid
    gc = np.floor((mx - grid.origin_x_m) / grid.resolution_m).astype(np.int64)
    gr = np.floor((my - grid.origin_y_m) / grid.resolution_m).astype(np.int64)
    inside = (gc >= 0) & (gc < grid.width) & (gr >= 0) & (gr < grid.height)
    occ = grid.occupancy()
    known_free = np.zeros(rows.size, dtype=bool)
    vals = occ[gr[inside], gc[inside]]
    known_free[inside] = (vals >= 0) & (vals < 50)
    return float(known_free.mean())
