"""The map colours, shared by the 2D console map (``web/js/mapview.js``) and the 3D view
(``server.sinks.viz3d``); ``tests/server/maps/test_palette.py`` checks the two agree.

Cells use the downloaded PGM's trinary rule (``mapping.map_codec.trinary_pixels``): free
white 254, occupied black 0, anything else grey 205. A cell a map revision sets by hand is
drawn, when marking is on, as the average of that shade and ``EDIT_TINT`` (integer halving,
so the browser computes the same bytes).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from mapping.map_codec import trinary_pixels

#: The colour hand-edited cells are mixed with (half and half).
EDIT_TINT = (255, 140, 0)
#: Overlays, as (r, g, b): the path driven, the live scan, the robot.
TRAIL_RGB = (30, 110, 230)
SCAN_RGB = (230, 40, 40)
ROBOT_RGB = (20, 160, 60)
#: Outside the grid.
BACKGROUND_RGB = (138, 143, 152)


def cell_rgb(
    occupancy: npt.NDArray[np.int8], edited: npt.NDArray[np.bool_] | None = None
) -> npt.NDArray[np.uint8]:
    """RGB (h, w, 3) of a grid, row 0 = the *highest* y (image order), edits tinted."""
    grey = trinary_pixels(occupancy).astype(np.uint16)
    rgb = np.repeat(grey[:, :, None], 3, axis=2)
    if edited is not None:
        mask = np.ascontiguousarray(np.asarray(edited, dtype=bool)[::-1])
        if mask.shape != grey.shape:
            raise ValueError(f"edit mask {mask.shape} does not match the grid {grey.shape}")
        tint = np.asarray(EDIT_TINT, dtype=np.uint16)
        rgb[mask] = (rgb[mask] + tint) // 2
    return rgb.astype(np.uint8)
