"""Scoring a built map against the simulated world's walls.

Precision: the share of the grid's occupied cells (p > 0.5) within one cell of a wall.
Recall: the share of the wall cells the laser truly hit (noise-free raycasts, nearer than
the preprocessing's ``d_th``) that have an occupied grid cell within one cell. Both work in
the map frame; ``map_from_world`` is T_map_world (the mapper starts at the map origin, so
for a run that starts at the world's ``start_pose`` it is ``start_pose.inverse()``).
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np
import numpy.typing as npt

from mapping.types import BoolArray, FloatArray, Pose2D
from sim.simulation import Simulation
from sim.world import World

#: Hits farther than this are not expected on the map (``PreprocessConfig.d_th_mm``).
DEFAULT_SEEN_RANGE_M = 4.0


class GridLike(Protocol):
    """What is needed of ``mapping.grid.OccupancyGrid``."""

    resolution_m: float
    origin_x_m: float
    origin_y_m: float
    width: int
    height: int

    def occupancy(self) -> npt.NDArray[np.int8]: ...


#: ``SeenWalls`` keeps one point per square of this size (far below any map cell).
SEEN_QUANTUM_M = 0.001
#: ... and folds its recent scans into that set once they hold this many points.
SEEN_FOLD_POINTS = 200_000


class SeenWalls:
    """World points the laser truly hit (call ``add`` at each scan).

    Bounded by the wall length seen, not by the number of scans (``serve --sim`` adds one
    every 0.1 s for as long as it runs): recent scans are folded into one point per
    ``quantum_m`` square (the square's first point kept) once they hold ``fold_points``.
    The scores rasterise to map cells of centimetres, so the dropped duplicates change
    nothing there.
    """

    def __init__(
        self,
        max_range_m: float = DEFAULT_SEEN_RANGE_M,
        quantum_m: float = SEEN_QUANTUM_M,
        fold_points: int = SEEN_FOLD_POINTS,
    ) -> None:
        self.max_range_m = max_range_m
        self.quantum_m = quantum_m
        self.fold_points = fold_points
        self._chunks: list[FloatArray] = []
        self._pending = 0

    def add(self, sim: Simulation, pose: Pose2D | None = None) -> None:
        """Record the noise-free hits of a scan from ``pose`` (default: the true pose)."""
        chunk = sim.laser.true_hit_points(pose or sim.true_pose(), self.max_range_m)
        self._chunks.append(chunk)
        self._pending += chunk.shape[0]
        if self._pending >= self.fold_points:
            self._fold()

    def _fold(self) -> None:
        pts = np.concatenate(self._chunks)
        keys = np.floor(pts / self.quantum_m).astype(np.int64)
        _, first = np.unique(keys, axis=0, return_index=True)
        kept: FloatArray = pts[np.sort(first)]
        self._chunks = [kept]
        # Fold again once as many new points have come in as the set holds (amortised).
        self._pending = -kept.shape[0]

    def points(self) -> FloatArray:
        return np.concatenate(self._chunks) if self._chunks else np.zeros((0, 2))


def _rasterise(grid: GridLike, pts: FloatArray) -> BoolArray:
    """Cells of ``grid`` that hold at least one of the (map frame) points."""
    out = np.zeros((grid.height, grid.width), dtype=bool)
    cols = np.floor((pts[:, 0] - grid.origin_x_m) / grid.resolution_m).astype(np.int64)
    rows = np.floor((pts[:, 1] - grid.origin_y_m) / grid.resolution_m).astype(np.int64)
    inside = (cols >= 0) & (cols < grid.width) & (rows >= 0) & (rows < grid.height)
    out[rows[inside], cols[inside]] = True
    return out


def _dilate(mask: BoolArray) -> BoolArray:
    """Grow a mask by one cell in all eight directions."""
    out = mask.copy()
    out[1:, :] |= mask[:-1, :]
    out[:-1, :] |= mask[1:, :]
    grown = out.copy()
    grown[:, 1:] |= out[:, :-1]
    grown[:, :-1] |= out[:, 1:]
    return grown


def _transform(points: FloatArray, t: Pose2D) -> FloatArray:
    c, s = math.cos(t.theta_rad), math.sin(t.theta_rad)
    x, y = points[:, 0], points[:, 1]
    return np.stack([t.x_m + c * x - s * y, t.y_m + s * x + c * y], axis=1)


def map_scores(
    grid: GridLike, world: World, seen_world: FloatArray, map_from_world: Pose2D
) -> tuple[float, float]:
    """(precision, recall) of ``grid`` against ``world`` (module docstring); NaN when there
    is nothing to score."""
    occupied = grid.occupancy() > 50
    walls = _rasterise(grid, _transform(world.occupied_points(), map_from_world))
    seen = _rasterise(grid, _transform(seen_world, map_from_world)) & walls
    n_occ, n_seen = int(occupied.sum()), int(seen.sum())
    precision = float((occupied & _dilate(walls)).sum()) / n_occ if n_occ else math.nan
    recall = float((seen & _dilate(occupied)).sum()) / n_seen if n_seen else math.nan
    return precision, recall
