"""The jitted inner loop of submap composition: one submap resampled into a global region.

Contract (the caller in ``mapping.compose`` guarantees it):

- ``acc_sum`` (float32), ``acc_count`` (int32) and ``acc_first`` (float32) are C-contiguous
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
    "int64(float32[:, ::1], int32[:, ::1], float32[:, ::1], float32[:, ::1], boolean[:, ::1], float64[::1])"
)

G_OX, G_OY, G_RES, S_OX, S_OY, S_RES, S_PX, S_PY, S_PTH, L0 = range(10)
N_PARAMS = 10


@njit(cache=True, nogil=True)
def _span(a: float, d: float, n: float, lo: float, hi: float) -> tuple[float, float]:
    """The part of [lo, hi] where ``0 <= a + c * d < n`` (possibly empty: lo > hi)."""
    if d > 0.0:
        return max(lo, -a / d), min(hi, (n - a) / d)
    if d < 0.0:
        return max(lo, (n - a) / d), min(hi, -a / d)
    if 0.0 <= a < n:
        return lo, hi
    return 1.0, 0.0


@njit(_SIG, cache=True, nogil=True, boundscheck=False)
def accumulate(
    acc_sum: npt.NDArray[np.float32],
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
    inv = 1.0 / sres
    # Submap cell coordinates are linear along a region row: (gx, gy) = (ax, ay) + col * (dx, dy).
    dgx = c * res * inv
    dgy = -s * res * inv
    fw = float(sw)
    fh = float(sh)
    touched = 0
    for r in range(rows):
        wy = goy + (r + 0.5) * res - py
        wx0 = gox + 0.5 * res - px
        ax = ((c * wx0 + s * wy) - sox) * inv
        ay = ((-s * wx0 + c * wy) - soy) * inv
        lo_c, hi_c = _span(ax, dgx, fw, 0.0, cols - 1.0)
        lo_c, hi_c = _span(ay, dgy, fh, lo_c, hi_c)
        if lo_c > hi_c:
            continue
        # One cell of slack each side; the bounds check below is exact.
        c0 = max(math.floor(lo_c) - 1, 0)
        c1 = min(math.ceil(hi_c) + 1, cols - 1)
        for col in range(c0, c1 + 1):
            gx = ax + col * dgx
            gy = ay + col * dgy
            if not (0.0 <= gx < fw and 0.0 <= gy < fh):
                continue
            i = int(gx)
            j = int(gy)
            if not sub_known[j, i]:
                continue
            v = sub_lo[j, i]
            n = acc_count[r, col]
            if n == 0:
                acc_first[r, col] = v
            acc_sum[r, col] += v - l0
            acc_count[r, col] = n + 1
            touched += 1
    return touched


_FIN_SIG = (
    "void(float32[:, ::1], int32[:, ::1], float32[:, ::1], float64, float64, float64,"
    " float32[:, ::1], int32[:, ::1])"
)


@njit(_FIN_SIG, cache=True, nogil=True, boundscheck=False)
def finalize(
    acc_sum: npt.NDArray[np.float32],
    acc_count: npt.NDArray[np.int32],
    acc_first: npt.NDArray[np.float32],
    l0: float,
    lmin: float,
    lmax: float,
    out_lo: npt.NDArray[np.float32],
    out_stamps: npt.NDArray[np.int32],
) -> None:
    """Accumulators -> log-odds and stamps (1 = observed, 0 = unknown) in one pass: one
    submap's value as is, several summed as evidence and clamped, ``l0`` where unknown."""
    rows, cols = acc_sum.shape
    for r in range(rows):
        for c in range(cols):
            n = acc_count[r, c]
            if n == 0:
                out_lo[r, c] = l0
                out_stamps[r, c] = 0
            elif n == 1:
                out_lo[r, c] = acc_first[r, c]
                out_stamps[r, c] = 1
            else:
                out_lo[r, c] = min(max(l0 + acc_sum[r, c], lmin), lmax)
                out_stamps[r, c] = 1


_DIFF_SIG = "boolean[:, ::1](float32[:, ::1], int32[:, ::1], float32[:, :], int32[:, :], int64)"


@njit(_DIFF_SIG, cache=True, nogil=True, boundscheck=False)
def diff_tiles(
    lo: npt.NDArray[np.float32],
    stamps: npt.NDArray[np.int32],
    live_lo: npt.NDArray[np.float32],
    live_stamps: npt.NDArray[np.int32],
    tile_size: int,
) -> npt.NDArray[np.bool_]:
    """Per tile of the region (row-major ``[tiles_y, tiles_x]``): does any cell differ in
    log-odds or observed-ness from the live grid's region?"""
    rows, cols = lo.shape
    ty = (rows + tile_size - 1) // tile_size
    tx = (cols + tile_size - 1) // tile_size
    out = np.zeros((ty, tx), dtype=np.bool_)
    for r in range(rows):
        tr = r // tile_size
        for c in range(cols):
            tc = c // tile_size
            if out[tr, tc]:
                continue
            if lo[r, c] != live_lo[r, c] or (stamps[r, c] != 0) != (live_stamps[r, c] != 0):
                out[tr, tc] = True
    return out
