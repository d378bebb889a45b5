"""The brush stroke's raster loop, compiled (numba, ``nogil``).

A long brush stroke is thousands of segments, each painted in its own window. Written as
numpy per segment, it held the GIL for most of a revision's commit, and the control thread
(``server.control.control_loop``) waited on it: the ``control`` bench's heavy-revision case
showed ticks 43 ms late at p99. This loop releases the GIL and computes every cell exactly
as the numpy form did (same operations in the same order, no fastmath), so a revision
rasterises to the same bytes.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from numba import njit


@njit(cache=True, nogil=True)
def paint_segments(
    out: npt.NDArray[np.int8],
    seg: npt.NDArray[np.float64],
    radius_m: float,
    origin_x_m: float,
    origin_y_m: float,
    res: float,
    col0: int,
    row0: int,
    value: int,
) -> None:  # pragma: no cover - compiled; tested through revision_shapes and its own tests
    """Set ``value`` in every cell of ``out`` (a window whose first cell is grid cell
    (``col0``, ``row0``)) whose centre lies within ``radius_m`` of a segment of ``seg``
    (n x 4: ax, ay, bx, by in metres)."""
    h, w = out.shape
    r = radius_m
    r2 = r * r
    v = np.int8(value)
    for k in range(seg.shape[0]):
        ax, ay, bx, by = seg[k, 0], seg[k, 1], seg[k, 2], seg[k, 3]
        c0 = max(col0, math.floor((min(ax, bx) - r - origin_x_m) / res))
        r0 = max(row0, math.floor((min(ay, by) - r - origin_y_m) / res))
        c1 = min(col0 + w, math.floor((max(ax, bx) + r - origin_x_m) / res) + 1)
        r1 = min(row0 + h, math.floor((max(ay, by) + r - origin_y_m) / res) + 1)
        if c0 >= c1 or r0 >= r1:
            continue
        dx, dy = bx - ax, by - ay
        len2 = dx * dx + dy * dy
        for row in range(r0, r1):
            cy = origin_y_m + (row + 0.5) * res
            for col in range(c0, c1):
                cx = origin_x_m + (col + 0.5) * res
                if len2 > 0.0:
                    t = ((cx - ax) * dx + (cy - ay) * dy) / len2
                    t = min(max(t, 0.0), 1.0)
                    ex = cx - (ax + t * dx)
                    ey = cy - (ay + t * dy)
                else:
                    ex = cx - ax
                    ey = cy - ay
                if ex * ex + ey * ey <= r2:
                    out[row - row0, col - col0] = v
