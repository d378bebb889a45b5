"""Operator keep-out zones: a bool mask with its own geometry, stored as a nav2 keepout mask.

nav2's keepout filter reads an ordinary map_server PGM+YAML in which occupied (black) cells
are keep-out and free (white) cells are not; we write that with ``mapping.mapfiles`` (trinary,
so a keep-out cell is 0 and any other cell 254) and read any mask nav2 would accept
(a cell is keep-out when its occupancy is >= the YAML's ``occupied_thresh``).

The mask lives beside the occupancy grid, never in it: mapping cannot overwrite a keep-out,
and the mask survives a grid growth (it is resampled by world position, ``on_grid``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from mapping import mapfiles
from mapping.grid import OccupancyGrid

BoolArray = npt.NDArray[np.bool_]


@dataclass(eq=False)
class KeepoutMask:
    """``mask[row, col]`` True = keep out; row 0 = lowest y; origin = lower-left corner."""

    mask: BoolArray
    resolution_m: float
    origin_x_m: float
    origin_y_m: float

    def __post_init__(self) -> None:
        self.mask = np.ascontiguousarray(self.mask, dtype=np.bool_)
        if self.mask.ndim != 2 or self.mask.size == 0:
            raise ValueError(f"keep-out mask must be a non-empty 2-D array, got {self.mask.shape}")
        if not (math.isfinite(self.resolution_m) and self.resolution_m > 0):
            raise ValueError(f"resolution_m: must be positive, got {self.resolution_m}")

    @classmethod
    def empty_like(cls, grid: OccupancyGrid) -> KeepoutMask:
        """An empty mask on the grid's geometry."""
        return cls(
            np.zeros((grid.height, grid.width), dtype=np.bool_),
            grid.resolution_m,
            grid.origin_x_m,
            grid.origin_y_m,
        )

    def paint_rect(self, x0_m: float, y0_m: float, x1_m: float, y1_m: float, keep_out: bool = True) -> int:
        """Set (or clear) every cell whose centre lies in the rectangle; returns the count."""
        xa, xb = sorted((x0_m, x1_m))
        ya, yb = sorted((y0_m, y1_m))
        res = self.resolution_m
        c0 = max(0, math.ceil((xa - self.origin_x_m) / res - 0.5))
        c1 = min(self.mask.shape[1] - 1, math.floor((xb - self.origin_x_m) / res - 0.5))
        r0 = max(0, math.ceil((ya - self.origin_y_m) / res - 0.5))
        r1 = min(self.mask.shape[0] - 1, math.floor((yb - self.origin_y_m) / res - 0.5))
        if c1 < c0 or r1 < r0:
            return 0
        self.mask[r0 : r1 + 1, c0 : c1 + 1] = keep_out
        return int((r1 - r0 + 1) * (c1 - c0 + 1))

    def on_grid(
        self, resolution_m: float, origin_x_m: float, origin_y_m: float, width: int, height: int
    ) -> BoolArray:
        """The mask sampled at the centres of another grid's cells (outside the mask: False)."""
        xs = origin_x_m + (np.arange(width) + 0.5) * resolution_m
        ys = origin_y_m + (np.arange(height) + 0.5) * resolution_m
        cols = np.floor((xs - self.origin_x_m) / self.resolution_m).astype(np.int64)
        rows = np.floor((ys - self.origin_y_m) / self.resolution_m).astype(np.int64)
        h, w = self.mask.shape
        cok = (cols >= 0) & (cols < w)
        rok = (rows >= 0) & (rows < h)
        out = np.zeros((height, width), dtype=np.bool_)
        sub = self.mask[np.ix_(rows[rok], cols[cok])]
        out[np.ix_(np.nonzero(rok)[0], np.nonzero(cok)[0])] = sub
        return out

    # --- nav2 keepout-mask files ------------------------------------------------------

    def _as_grid(self) -> OccupancyGrid:
        occ = np.where(self.mask, 100, 0).astype(np.int8)
        return OccupancyGrid.from_occupancy(occ, self.resolution_m, self.origin_x_m, self.origin_y_m)

    def pgm_yaml_bytes(self, image_name: str = "keepout.pgm") -> tuple[bytes, bytes]:
        """(PGM, YAML) bytes of the mask as a nav2 keepout mask (for a download)."""
        return mapfiles.pgm_yaml_bytes(self._as_grid(), image_name)

    def save(self, pgm_path: str | Path, yaml_path: str | Path | None = None) -> None:
        """Write the mask as PGM+YAML (atomically, like a map)."""
        mapfiles.save_pgm_yaml(self._as_grid(), pgm_path, yaml_path)

    @classmethod
    def _from_grid(cls, grid: OccupancyGrid) -> KeepoutMask:
        occ = grid.occupancy()
        return cls(
            occ >= round(mapfiles.OCCUPIED_THRESH * 100), grid.resolution_m, grid.origin_x_m, grid.origin_y_m
        )

    @classmethod
    def load(cls, yaml_path: str | Path) -> KeepoutMask:
        """Read a keepout mask's YAML and image.

        Raises:
            mapping.mapfiles.MapFileError: unreadable or malformed files.
        """
        return cls._from_grid(mapfiles.load_map_yaml(yaml_path))

    @classmethod
    def from_bytes(cls, image: bytes, yaml_bytes: bytes) -> KeepoutMask:
        """Read a keepout mask from in-memory image + YAML bytes (an upload)."""
        return cls._from_grid(mapfiles.load_pgm_yaml_bytes(image, yaml_bytes))
