"""Whole-region writes into an ``OccupancyGrid``: what ``mapping.compose`` swaps in.

A mixin of :class:`mapping.grid.OccupancyGrid` (kept apart so ``grid.py`` stays small).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

Float32Array = npt.NDArray[np.float32]


class RegionWrites:
    """``write_region`` and the read-only ``stamps`` view of an ``OccupancyGrid``."""

    logodds: Float32Array
    _stamps: npt.NDArray[np.int32]
    width: int
    height: int
    version: int

    def write_region(
        self, col0: int, row0: int, logodds: Float32Array, stamps: npt.NDArray[np.int32], normalised: bool
    ) -> tuple[Float32Array, npt.NDArray[np.int32]] | None:
        """Replace the cells ``[row0:row0+h, col0:col0+w]`` with a re-composed region
        (``mapping.compose``): log-odds as given, observed where ``stamps != 0``
        (``normalised``: they are already 0/1). Bumps the version. A region that covers
        the whole grid is taken over without a copy (the caller gives the arrays up) and
        the replaced arrays are returned (for reuse; a reader that still holds them sees
        them change), else None.
        """
        h, w = logodds.shape
        fits = col0 >= 0 and row0 >= 0 and col0 + w <= self.width and row0 + h <= self.height
        if stamps.shape != (h, w) or not fits:
            raise ValueError(
                f"region {w} x {h} at ({col0}, {row0}) does not fit {self.width} x {self.height}"
            )
        # Stamp 1 = observed, by no scan of this grid's numbering (scan stamps start at 2).
        if (h, w) == (self.height, self.width) and logodds.dtype == np.float32 and stamps.dtype == np.int32:
            if not normalised:
                np.minimum(stamps, 1, out=stamps)
            old = self.logodds, self._stamps
            self.logodds = np.ascontiguousarray(logodds)
            self._stamps = np.ascontiguousarray(stamps)
            self.version += 1
            return old
        sl = (slice(row0, row0 + h), slice(col0, col0 + w))
        self.logodds[sl] = logodds
        self._stamps[sl] = stamps if normalised else np.minimum(stamps, 1)
        self.version += 1
        return None

    @property
    def stamps(self) -> npt.NDArray[np.int32]:
        """Per-cell stamps of the kernel (0 = never observed); read-only."""
        return self._stamps
