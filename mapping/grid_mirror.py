"""A second target for one scan's ray walk: ``OccupancyGrid.integrate(..., mirror=...)``.

With submaps (``mapping.submaps``) every scan goes into the live grid and into the active
submap. When the submap is an unrotated grid whose cells lie on the live grid's cell
lattice, the kernel walks the scan's rays once and applies each cell update to both grids
(each clamped on its own value), instead of walking them once per grid.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:
    from mapping.grid import OccupancyGrid

Float32Array = npt.NDArray[np.float32]


@dataclass(frozen=True, slots=True)
class Mirror:
    """``OccupancyGrid.integrate``'s second target: ``grid``, whose own frame sits at world
    ``(frame_x_m, frame_y_m)`` unrotated; its cell corners must lie on the integrating
    grid's cell lattice."""

    grid: OccupancyGrid
    frame_x_m: float
    frame_y_m: float

    def target(self, into: OccupancyGrid) -> tuple[Float32Array, npt.NDArray[np.int32], int, int]:
        """(log-odds, stamps, column offset, row offset) of the mirror in ``into``'s cells."""
        g = self.grid
        if g.resolution_m != into.resolution_m:
            raise ValueError(f"mirror resolution {g.resolution_m} != {into.resolution_m}")
        fc = (self.frame_x_m + g.origin_x_m - into.origin_x_m) / into.resolution_m
        fr = (self.frame_y_m + g.origin_y_m - into.origin_y_m) / into.resolution_m
        dc, dr = round(fc), round(fr)
        if abs(fc - dc) > 1e-6 or abs(fr - dr) > 1e-6:
            raise ValueError(f"mirror cells are off the grid's lattice by ({fc - dc}, {fr - dr}) cells")
        return g.logodds, g.stamps, dc, dr
