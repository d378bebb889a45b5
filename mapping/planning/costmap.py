"""The costmap: the occupancy grid turned into a traversal cost per cell for the planner.

Layers, strongest first (``Costmap.layer`` holds which one decided each cell):

- ``KEEPOUT``: operator keep-out zones (``mapping.planning.keepout``); impassable. They are
  a layer of their own, so mapping never overwrites them. With ``keepout_inflated`` (the
  default) they are also inflated like obstacles, so the lethal zone keeps the robot's
  centre ``lethal_radius_m`` away and its sides out of the zone, not only its centre.
- ``OBSTACLE``: cells with occupancy >= ``occupied_threshold``; ``SCAN``: the end points of
  the latest scan, marked before the grid has caught up with them. Both impassable.
- ``LETHAL``: within ``lethal_radius_m`` of an obstacle (centre to centre); impassable for
  the robot's centre.
- ``UNKNOWN``: never observed; impassable with ``unknown="forbidden"``, else cost
  ``unknown_cost``.
- ``INFLATED``: within ``inflation_radius_m`` of an obstacle; cost ``1 + w exp(-k (d - r))``.
- ``FREE``: cost 1.

Inflation geometry: the footprint is a ``length_m`` x ``width_m`` rectangle (1.0 x 0.5 m).
The lethal zone uses the *inscribed* radius (half the width) plus ``padding_m``: closer than
that, any heading of the body overlaps the obstacle. The cost gradient runs out to the
*circumscribed* radius (half the diagonal, 0.56 m) plus ``padding_m``: inside it, a turn on
the spot may sweep a corner into the obstacle, so paths keep away from walls where there is
room, and still pass a 1.2 m door. The local controller checks the real rectangle against
the scan, so the gradient is a preference, not the collision test.

Every cost is >= 1 (the planner's A* heuristic relies on it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from mapping.grid import OccupancyGrid
from mapping.planning import kernels
from mapping.planning.keepout import KeepoutMask

FREE = 0
INFLATED = 1
UNKNOWN = 2
LETHAL = 3
OBSTACLE = 4
SCAN = 5
KEEPOUT = 6

LAYER_NAMES = {
    FREE: "free",
    INFLATED: "near an obstacle",
    UNKNOWN: "unknown space",
    LETHAL: "too close to an obstacle",
    OBSTACLE: "an obstacle",
    SCAN: "an obstacle (latest scan)",
    KEEPOUT: "a keep-out zone",
}

Float32Array = npt.NDArray[np.float32]
UInt8Array = npt.NDArray[np.uint8]
BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True, slots=True)
class CostmapConfig:
    """Footprint, inflation and unknown-space policy (see the module docstring)."""

    length_m: float = 1.0
    width_m: float = 0.5
    padding_m: float = 0.05
    #: Peak extra cost at the edge of the lethal zone, and its decay rate per metre.
    inflation_weight: float = 8.0
    inflation_decay_per_m: float = 4.0
    occupied_threshold: int = 65
    free_threshold: int = 20
    unknown: Literal["forbidden", "cost"] = "cost"
    unknown_cost: float = 3.0
    #: Inflate keep-out zones like obstacles (else only their own cells are impassable).
    keepout_inflated: bool = True

    def __post_init__(self) -> None:
        for key in ("length_m", "width_m"):
            value = getattr(self, key)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{key}: must be a positive number, got {value}")
        if self.width_m > self.length_m:
            raise ValueError(f"width_m: must not exceed length_m ({self.width_m} > {self.length_m})")
        for key in ("padding_m", "inflation_weight", "inflation_decay_per_m"):
            value = getattr(self, key)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{key}: must be >= 0, got {value}")
        if not 0 <= self.free_threshold < self.occupied_threshold <= 100:
            raise ValueError("free_threshold/occupied_threshold: need 0 <= free < occupied <= 100")
        if self.unknown not in ("forbidden", "cost"):
            raise ValueError(f"unknown: must be 'forbidden' or 'cost', got {self.unknown!r}")
        if not (math.isfinite(self.unknown_cost) and self.unknown_cost >= 1):
            raise ValueError(f"unknown_cost: must be >= 1, got {self.unknown_cost}")

    @property
    def inscribed_radius_m(self) -> float:
        return 0.5 * self.width_m

    @property
    def circumscribed_radius_m(self) -> float:
        return 0.5 * math.hypot(self.length_m, self.width_m)

    @property
    def lethal_radius_m(self) -> float:
        return self.inscribed_radius_m + self.padding_m

    @property
    def inflation_radius_m(self) -> float:
        return self.circumscribed_radius_m + self.padding_m


@dataclass(frozen=True, eq=False)
class Costmap:
    """Per-cell cost (float32, >= 1, inf = impassable) and deciding layer (uint8), on the
    grid's geometry (row 0 = lowest y). ``free``/``unknown`` are the grid's own classes
    (frontier detection uses them); ``version`` is the grid version it was built from."""

    cost: Float32Array
    layer: UInt8Array
    free: BoolArray
    unknown: BoolArray
    resolution_m: float
    origin_x_m: float
    origin_y_m: float
    version: int = 0

    @property
    def height(self) -> int:
        return int(self.cost.shape[0])

    @property
    def width(self) -> int:
        return int(self.cost.shape[1])

    def world_to_cell(self, x_m: float, y_m: float) -> tuple[int, int] | None:
        """(col, row) of the cell holding the point, or None outside (half-open bounds)."""
        gx = (x_m - self.origin_x_m) / self.resolution_m
        gy = (y_m - self.origin_y_m) / self.resolution_m
        if not (0.0 <= gx < self.width and 0.0 <= gy < self.height):
            return None
        return int(gx), int(gy)

    def cell_to_world(self, col: int, row: int) -> tuple[float, float]:
        return (
            self.origin_x_m + (col + 0.5) * self.resolution_m,
            self.origin_y_m + (row + 0.5) * self.resolution_m,
        )

    def passable(self, col: int, row: int) -> bool:
        return bool(np.isfinite(self.cost[row, col]))

    def layer_name(self, col: int, row: int) -> str:
        return LAYER_NAMES[int(self.layer[row, col])]


def _disc_offsets(
    radius_cells: float,
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], npt.NDArray[np.float64]]:
    reach = math.floor(radius_cells)
    dr, dc = np.mgrid[-reach : reach + 1, -reach : reach + 1]
    d = np.hypot(dr, dc).ravel()
    keep = d <= radius_cells
    return dr.ravel()[keep].astype(np.int64), dc.ravel()[keep].astype(np.int64), d[keep]


def obstacle_distance_m(obstacle: BoolArray, resolution_m: float, max_m: float) -> npt.NDArray[np.float64]:
    """Distance (m, centre to centre) from each cell to the nearest obstacle cell, exact up
    to ``max_m`` and ``inf`` beyond it; 0 on obstacle cells."""
    max_cells = max_m / resolution_m
    off_r, off_c, off_d = _disc_offsets(max_cells)
    out = np.full(obstacle.shape, np.inf, dtype=np.float64)
    kernels.inflate_distance(np.ascontiguousarray(obstacle), off_r, off_c, off_d, out)
    out *= resolution_m
    return out


def build_costmap(
    occupancy: npt.ArrayLike,
    resolution_m: float,
    origin_x_m: float,
    origin_y_m: float,
    config: CostmapConfig | None = None,
    *,
    keepout: BoolArray | None = None,
    scan_xy: npt.ArrayLike | None = None,
    version: int = 0,
) -> Costmap:
    """The costmap of an int8 occupancy array (-1 unknown, 0..100; ``OccupancyGrid.occupancy``).

    Args:
        keepout: bool array of the occupancy's shape, True = keep out
            (``KeepoutMask.on_grid`` resamples a stored mask onto the grid).
        scan_xy: [n, 2] world points of the latest scan's hits, marked as obstacles.
    """
    cfg = config if config is not None else CostmapConfig()
    occ = np.asarray(occupancy)
    if occ.ndim != 2 or occ.size == 0:
        raise ValueError(f"occupancy must be a non-empty 2-D array, got shape {occ.shape}")
    h, w = occ.shape
    unknown = occ < 0
    obstacle = occ >= cfg.occupied_threshold
    free = (~unknown) & (occ <= cfg.free_threshold)
    scan = np.zeros((h, w), dtype=np.bool_)
    if scan_xy is not None:
        pts = np.asarray(scan_xy, dtype=np.float64).reshape(-1, 2)
        cols = np.floor((pts[:, 0] - origin_x_m) / resolution_m)
        rows = np.floor((pts[:, 1] - origin_y_m) / resolution_m)
        inside = (cols >= 0) & (cols < w) & (rows >= 0) & (rows < h)
        scan[rows[inside].astype(np.int64), cols[inside].astype(np.int64)] = True
    ko: BoolArray | None = None
    if keepout is not None:
        ko = np.asarray(keepout, dtype=np.bool_)
        if ko.shape != (h, w):
            raise ValueError(f"keepout shape {ko.shape} does not match the occupancy {occ.shape}")
    sources = obstacle | scan
    if ko is not None and cfg.keepout_inflated:
        sources |= ko
    dist = obstacle_distance_m(sources, resolution_m, cfg.inflation_radius_m)
    layer = np.full((h, w), FREE, dtype=np.uint8)
    cost = np.ones((h, w), dtype=np.float32)
    near = np.isfinite(dist)
    extra = cfg.inflation_weight * np.exp(-cfg.inflation_decay_per_m * (dist[near] - cfg.lethal_radius_m))
    cost[near] += extra.astype(np.float32)
    layer[near] = INFLATED
    if cfg.unknown == "forbidden":
        cost[unknown] = np.inf
    else:
        cost[unknown] = np.maximum(cost[unknown], np.float32(cfg.unknown_cost))
    layer[unknown] = UNKNOWN
    lethal = dist <= cfg.lethal_radius_m + 1e-9
    cost[lethal] = np.inf
    layer[lethal] = LETHAL
    cost[obstacle] = np.inf
    layer[obstacle] = OBSTACLE
    scan_only = scan & ~obstacle
    cost[scan_only] = np.inf
    layer[scan_only] = SCAN
    if ko is not None:
        cost[ko] = np.inf
        layer[ko] = KEEPOUT
    return Costmap(cost, layer, free, unknown, resolution_m, origin_x_m, origin_y_m, version)


def costmap_of_grid(
    grid: OccupancyGrid,
    config: CostmapConfig | None = None,
    *,
    keepout: KeepoutMask | None = None,
    scan_xy: npt.ArrayLike | None = None,
) -> Costmap:
    """``build_costmap`` of a live ``OccupancyGrid`` (its occupancy, geometry and version),
    with a stored keep-out mask resampled onto the grid's cells."""
    ko = None
    if keepout is not None:
        ko = keepout.on_grid(grid.resolution_m, grid.origin_x_m, grid.origin_y_m, grid.width, grid.height)
    return build_costmap(
        grid.occupancy(),
        grid.resolution_m,
        grid.origin_x_m,
        grid.origin_y_m,
        config,
        keepout=ko,
        scan_xy=scan_xy,
        version=grid.version,
    )
