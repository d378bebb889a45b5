"""Grid raycasting kernel (numba): exact ray / occupied-cell intersection by grid traversal.

The kernel walks each ray cell by cell (Amanatides & Woo's traversal) through a boolean
occupancy grid and returns the distance at which the ray enters the first occupied cell.
Coordinates are in cell units relative to cell (0, 0)'s lower-left corner; callers convert
from metres (see ``sim.world.World.raycast``).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from numba import njit

_BIG = 1e30


@njit(cache=True, nogil=True)
def _cast_one(
    occupied: npt.NDArray[np.bool_], x0: float, y0: float, dx: float, dy: float, max_t: float
) -> float:
    height, width = occupied.shape
    col = math.floor(x0)
    row = math.floor(y0)
    if 0 <= col < width and 0 <= row < height and occupied[row, col]:
        return 0.0
    step_c = 1 if dx > 0.0 else -1
    step_r = 1 if dy > 0.0 else -1
    if dx != 0.0:
        next_x = col + 1.0 if dx > 0.0 else float(col)
        t_max_x = (next_x - x0) / dx
        t_delta_x = abs(1.0 / dx)
    else:
        t_max_x = _BIG
        t_delta_x = _BIG
    if dy != 0.0:
        next_y = row + 1.0 if dy > 0.0 else float(row)
        t_max_y = (next_y - y0) / dy
        t_delta_y = abs(1.0 / dy)
    else:
        t_max_y = _BIG
        t_delta_y = _BIG
    while True:
        if t_max_x < t_max_y:
            t = t_max_x
            col += step_c
            t_max_x += t_delta_x
        else:
            t = t_max_y
            row += step_r
            t_max_y += t_delta_y
        if t > max_t:
            return math.inf
        if col < 0 or row < 0 or col >= width or row >= height:
            # Leaving the grid while moving away from it: nothing more to hit.
            if (col < 0 and step_c < 0) or (col >= width and step_c > 0):
                return math.inf
            if (row < 0 and step_r < 0) or (row >= height and step_r > 0):
                return math.inf
            continue
        if occupied[row, col]:
            return t


@njit(cache=True, nogil=True)
def cast_rays(
    occupied: npt.NDArray[np.bool_],
    x0: float,
    y0: float,
    angles: npt.NDArray[np.float64],
    max_t: float,
) -> npt.NDArray[np.float64]:
    """Distances (cell units) from ``(x0, y0)`` along each angle to the first occupied cell.

    Returns ``inf`` for rays that hit nothing within ``max_t``.
    """
    out = np.empty(angles.shape[0], dtype=np.float64)
    for i in range(angles.shape[0]):
        out[i] = _cast_one(occupied, x0, y0, math.cos(angles[i]), math.sin(angles[i]), max_t)
    return out
