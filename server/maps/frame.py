"""A whole-map occupancy snapshot handed to output sinks (the 3D view)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt


@dataclass(frozen=True, slots=True)
class MapFrame:
    """One occupancy snapshot (int8: -1 unknown, 0..100 occupied %), row 0 = lowest y;
    ``edited`` (same shape) marks the cells an active map revision sets by hand."""

    occupancy: npt.NDArray[np.int8]
    origin_x_m: float
    origin_y_m: float
    resolution_m: float
    edited: npt.NDArray[np.bool_] | None = None
