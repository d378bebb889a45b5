"""Read-out of an ``OccupancyGrid``: probabilities, occupancy values, tiles, the known mask.

A mixin of :class:`mapping.grid.OccupancyGrid` (kept apart so ``grid.py`` stays small).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

Int8Array = npt.NDArray[np.int8]
Float32Array = npt.NDArray[np.float32]
BoolArray = npt.NDArray[np.bool_]


class ReadOut:
    """The read-only views of an ``OccupancyGrid``."""

    logodds: Float32Array
    _stamps: npt.NDArray[np.int32]
    width: int
    height: int
    tile_size: int
    tiles_x: int
    tiles_y: int

    def known_mask(self) -> BoolArray:
        """True where some scan (or a loaded map) has observed the cell."""
        known: BoolArray = self._stamps != 0
        return known

    def probability(self) -> Float32Array:
        """Occupancy probability per cell (``p_init`` where unknown), float32 [height, width]."""
        return (1.0 / (1.0 + np.exp(-self.logodds))).astype(np.float32)

    def _occupancy_of(self, logodds: Float32Array, stamps: npt.NDArray[np.int32]) -> Int8Array:
        p = 1.0 / (1.0 + np.exp(-logodds.astype(np.float64)))
        occ = np.rint(p * 100.0).astype(np.int8)
        occ[stamps == 0] = -1
        return occ

    def occupancy(self) -> Int8Array:
        """int8 [height, width]: -1 unknown, else probability x 100 rounded (0..100)."""
        return self._occupancy_of(self.logodds, self._stamps)

    def tile_bounds(self, tc: int, tr: int) -> tuple[int, int, int, int]:
        """(col0, row0, w, h) of tile (tc, tr); edge tiles may be smaller than tile_size.

        Raises:
            IndexError: the tile is outside the grid.
        """
        if not (0 <= tc < self.tiles_x and 0 <= tr < self.tiles_y):
            raise IndexError(f"tile ({tc}, {tr}) outside {self.tiles_x} x {self.tiles_y} tiles")
        ts = self.tile_size
        col0, row0 = tc * ts, tr * ts
        return col0, row0, min(ts, self.width - col0), min(ts, self.height - row0)

    def tile_occupancy(self, tc: int, tr: int) -> Int8Array:
        """``occupancy()`` of one tile, int8 [h, w] (see ``tile_bounds``)."""
        col0, row0, w, h = self.tile_bounds(tc, tr)
        sl = (slice(row0, row0 + h), slice(col0, col0 + w))
        return self._occupancy_of(self.logodds[sl], self._stamps[sl])
