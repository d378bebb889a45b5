"""The jitted inner loop of submap composition: one submap resampled into a global region.

Contract (the caller in ``mapping.compose`` guarantees it):

- ``acc_sum`` (float64), ``acc_count`` (int32) and ``acc_first`` (float32) are C-contiguous
  ``[rows, cols]`` accumulators of one rectangular region of the global grid whose cell
  (0, 0) has its lower-left corner at world ``(params[G_OX], params[G_OY])``.
- ``sub_lo`` (float32) and ``sub_known`` (bool) are the submap's ``[h, w]`` log-odds and
  observed mask in the submap's own frame (origin ``S_OX``, ``S_OY`` in that frame).
- The submap frame sits at world pose ``(S_PX, S_PY, S_PTH)``.

Resampling is nearest-neighbour by inverse mapping: every global cell whose centre falls on
an observed submap cell takes that cell, so each global cell gets at most one value per
submap, whatever the rotation. Per global cell the caller keeps the number of contributing
submaps, the first value (a cell seen by one submap keeps its log-odds bit for bit) and the
sum of ``value - l0`` (the log-odds of independent evidence add up).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from numba import njit

_SIG = (
    "int64(float64[:, ::1], int32[:, ::1], float32[:, ::1], float32[:, ::1], boolean[:, ::1], float64[::1])"
)

G_OX, G_OY, G_RES, S_OX, S_OY, S_RES, S_PX, S_PY, S_PTH, L0 = range(10)
N_PARAMS = 10


@njit(_SIG, cache=True, nogil=True, boundscheck=False)
def accumulate(
    acc_sum: npt.NDArray[np.float64],
    acc_count: npt.NDArray[np.int32],
    acc_first: npt.NDArray[np.float32],
    sub_lo: npt.NDArray[np.float32],
    sub_known: npt.NDArray[np.bool_],
    params: npt.NDArray[np.float64],
) -> int:
    """Add one submap to the region accumulators; returns the number of cells it touched."""
    rows, cols = acc_sum.shape
    sh, sw = sub_lo.shape
    gox = params[G_OX]
    goy = params[G_OY]
    res = params[G_RES]
    sox = params[S_OX]
    soy = params[S_OY]
    sres = params[S_RES]
    px = params[S_PX]
    py = params[S_PY]
    c = math.cos(params[S_PTH])
    s = math.sin(params[S_PTH])
    l0 = params[L0]
    # World bounding box of the submap rectangle, as region cells (clipped).
    xmin = 1e300
    xmax = -1e300
    ymin = 1e300
    ymax = -1e300
    for k in range(4):
        lx = sox + (sw * sres if k & 1 else 0.0)
        ly = soy + (sh * sres if k & 2 else 0.0)
        wx = px + c * lx - s * ly
        wy = py + s * lx + c * ly
        xmin = min(xmin, wx)
        xmax = max(xmax, wx)
        ymin = min(ymin, wy)
        ymax = max(ymax, wy)
    c0 = max(math.floor((xmin - gox) / res) - 1, 0)
    c1 = min(math.floor((xmax - gox) / res) + 1, cols - 1)
    r0 = max(math.floor((ymin - goy) / res) - 1, 0)
    r1 = min(math.floor((ymax - goy) / res) + 1, rows - 1)
    inv = 1.0 / sres
    touched = 0
    for r in range(r0, r1 + 1):
        dy = goy + (r + 0.5) * res - py
        for col in range(c0, c1 + 1):
            dx = gox + (col + 0.5) * res - px
            # World -> submap frame (R^T (p - t)), then submap cell.
            gx = ((c * dx + s * dy) - sox) * inv
            gy = ((-s * dx + c * dy) - soy) * inv
            if not (0.0 <= gx < sw and 0.0 <= gy < sh):
                continue
            i = int(gx)
            j = int(gy)
            if not sub_known[j, i]:
                continue
            v = sub_lo[j, i]
            if acc_count[r, col] == 0:
                acc_first[r, col] = v
            acc_sum[r, col] += v - l0
            acc_count[r, col] += 1
            touched += 1
    return touched
