"""The jitted loops of submap composition: submaps resampled into a global region.

Contract (the caller in ``mapping.compose`` guarantees it):

- ``acc_sum`` (float32, evidence sums), ``count`` (int32; the output stamps) and ``first``
  (float32; the output log-odds) are C-contiguous ``[rows, cols]`` arrays of one
  rectangular region of the global grid whose cell (0, 0) has its lower-left corner at
  world ``(params[G_OX], params[G_OY])``; the region starts on a tile boundary.
- ``sub_lo`` (float32) and ``sub_known`` (bool) are the submap's ``[h, w]`` log-odds and
  observed mask in the submap's own frame (origin ``S_OX``, ``S_OY`` in that frame).
- The submap frame sits at world pose ``(S_PX, S_PY, S_PTH)``.

Resampling is nearest-neighbour by inverse mapping: every global cell whose centre falls on
an observed submap cell takes that cell, so each global cell gets at most one value per
submap, whatever the rotation. Per global cell the caller keeps the number of contributing
submaps, the first value (a cell seen by one submap keeps its log-odds bit for bit) and the
sum of ``value - l0`` (the log-odds of independent evidence add up).

Bands: a band is ``tile_size`` rows of the region; a thread composes the bands ``start,
start + step, ...`` (clear, every submap in order, finalize and diff, each kernel releasing
the GIL), so two threads compose one region at once without sharing a cell, and the result
does not depend on the number of threads.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from numba import njit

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


#: ``params`` of :func:`accumulate_bands`, then the region rows ``[ROW0, ROW1)`` the
#: piece's footprint may cover.
ROW0, ROW1 = N_PARAMS, N_PARAMS + 1
N_BAND_PARAMS = N_PARAMS + 2


_CLEAR_SIG = "void(float32[:, ::1], int32[:, ::1], int64, int64, int64)"


@njit(_CLEAR_SIG, cache=True, nogil=True, boundscheck=False)
def clear_bands(
    acc_sum: npt.NDArray[np.float32], count: npt.NDArray[np.int32], tile_size: int, start: int, step: int
) -> None:
    """Zero the sum and the count of the thread's bands."""
    rows, cols = acc_sum.shape
    for b in range(start, (rows + tile_size - 1) // tile_size, step):
        for r in range(b * tile_size, min((b + 1) * tile_size, rows)):
            for c in range(cols):
                acc_sum[r, c] = 0.0
                count[r, c] = 0


_ACC_BANDS_SIG = (
    "int64(float32[:, ::1], int32[:, ::1], float32[:, ::1], float32[:, ::1], boolean[:, ::1],"
    " float64[::1], int64, int64, int64)"
)


@njit(_ACC_BANDS_SIG, cache=True, nogil=True, boundscheck=False)
def accumulate_bands(
    acc_sum: npt.NDArray[np.float32],
    count: npt.NDArray[np.int32],
    first: npt.NDArray[np.float32],
    sub_lo: npt.NDArray[np.float32],
    sub_known: npt.NDArray[np.bool_],
    params: npt.NDArray[np.float64],
    tile_size: int,
    start: int,
    step: int,
) -> int:
    """Add one submap to the thread's bands of the region accumulators (only the rows its
    footprint covers); returns the number of cells it touched."""
    rows, cols = acc_sum.shape
    sh, sw = sub_lo.shape
    gox = params[G_OX]
    goy = params[G_OY]
    res = params[G_RES]
    sox = params[S_OX]
    soy = params[S_OY]
    px = params[S_PX]
    py = params[S_PY]
    c = math.cos(params[S_PTH])
    s = math.sin(params[S_PTH])
    l0 = params[L0]
    inv = 1.0 / params[S_RES]
    dgx = c * res * inv
    dgy = -s * res * inv
    fw = float(sw)
    fh = float(sh)
    row0 = max(int(params[ROW0]), 0)
    row1 = min(int(params[ROW1]), rows)
    touched = 0
    first_band = row0 // tile_size
    # The first of the thread's bands at or after the piece's first row.
    b = first_band + (start - first_band) % step
    while b * tile_size < row1:
        for r in range(max(b * tile_size, row0), min((b + 1) * tile_size, row1)):
            wy = goy + (r + 0.5) * res - py
            wx0 = gox + 0.5 * res - px
            ax = ((c * wx0 + s * wy) - sox) * inv
            ay = ((-s * wx0 + c * wy) - soy) * inv
            lo_c, hi_c = _span(ax, dgx, fw, 0.0, cols - 1.0)
            lo_c, hi_c = _span(ay, dgy, fh, lo_c, hi_c)
            if lo_c > hi_c:
                continue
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
                n = count[r, col]
                if n == 0:
                    first[r, col] = v
                acc_sum[r, col] += v - l0
                count[r, col] = n + 1
                touched += 1
        b += step
    return touched


_FIN_BANDS_SIG = (
    "void(float32[:, ::1], float32[:, ::1], int32[:, ::1], float64, float64, float64,"
    " float32[:, :], int32[:, :], boolean, int64, int64, int64, boolean[:, ::1])"
)


@njit(_FIN_BANDS_SIG, cache=True, nogil=True, boundscheck=False)
def finalize_bands(
    acc_sum: npt.NDArray[np.float32],
    lo: npt.NDArray[np.float32],
    stamps: npt.NDArray[np.int32],
    l0: float,
    lmin: float,
    lmax: float,
    live_lo: npt.NDArray[np.float32],
    live_stamps: npt.NDArray[np.int32],
    diff: bool,
    tile_size: int,
    start: int,
    step: int,
    out_tiles: npt.NDArray[np.bool_],
) -> None:
    """Accumulators -> log-odds and stamps (1 = observed, 0 = unknown), in place over the
    thread's bands (``lo`` holds the first values, ``stamps`` the counts): one submap's value
    as is, several summed as evidence and clamped, ``l0`` where unknown. With ``diff``, in
    the same pass, flag per tile (row-major ``[tiles_y, tiles_x]``) whether any cell differs
    in log-odds or observed-ness from the live grid's region ``live_*``."""
    rows, cols = lo.shape
    for b in range(start, (rows + tile_size - 1) // tile_size, step):
        for r in range(b * tile_size, min((b + 1) * tile_size, rows)):
            for col in range(cols):
                n = stamps[r, col]
                if n == 0:
                    lo[r, col] = l0
                elif n > 1:
                    lo[r, col] = min(max(l0 + acc_sum[r, col], lmin), lmax)
                    stamps[r, col] = 1
            if diff:
                for col in range(cols):
                    tc = col // tile_size
                    if out_tiles[b, tc]:
                        continue
                    if lo[r, col] != live_lo[r, col] or (stamps[r, col] != 0) != (live_stamps[r, col] != 0):
                        out_tiles[b, tc] = True
