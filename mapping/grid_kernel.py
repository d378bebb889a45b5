"""The jitted inner loop of ``OccupancyGrid.integrate``: one fused ray walk per scan.

Contract (the caller in ``grid.py`` guarantees it):

- ``logodds`` and ``stamps`` are C-contiguous ``[height, width]`` arrays; ``tile_stamps`` is the
  flattened ``[tiles_y, tiles_x]`` array; ``changed`` has room for every tile (``tiles_y * tiles_x`` rows).
- ``stamps`` records, per cell, the last scan that touched it: ``2 * scan_id`` for a
  pass-through, ``2 * scan_id + 1`` for a hit, ``0`` for a cell never observed. That makes
  "each cell at most once per scan, hits first" cost O(cells on the rays), never O(grid).
- ``scan_id >= 1`` is new for every call, and ``2 * scan_id + 1`` fits in int32 (the caller
  renumbers before it would overflow).
- ``params`` holds, in order: sensor x_m, y_m, theta_rad (T_world_laser), origin_x_m,
  origin_y_m, resolution_m, hit log-odds delta, miss log-odds delta, lower clamp, upper clamp,
  distance fade (m; 0 = off). Scalars travel packed in one array because every numba argument
  costs dispatch time, and the call must stay cheap at tens of thousands of scans per second.
- A beam clears the cells its ray crosses before the cell its range ends in, hit or not; that
  end cell is marked occupied by a hit and left alone otherwise (``grid.py`` says why).

The signatures are explicit, so the import compiles eagerly and ``cache=True`` keeps the
machine code on disk: a fresh interpreter loads it instead of compiling.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from numba import njit

_SIG = (
    "UniTuple(int64, 2)(float32[:, ::1], int32[:, ::1], int32[::1], int64[:, ::1], int64,"
    " float64[::1], float64[::1], float64[::1], boolean[::1], int64, int64,"
    " float32[:, ::1], int32[:, ::1], int64, int64)"
)

# Index of each scalar inside ``params``.
P_SX, P_SY, P_STHETA, P_OX, P_OY, P_RES, P_LHIT, P_LMISS, P_LMIN, P_LMAX, P_FADE = range(11)
N_PARAMS = 11
#: Beams beyond these are rejected (the kernel returns ``(-1, index)`` and changes nothing).
MAX_RANGE_M = 1.0e6
MAX_ANGLE_RAD = 1.0e6


@njit(cache=True, nogil=True, boundscheck=False, inline="always")
def _mirror(
    lo: npt.NDArray[np.float32],
    stamps: npt.NDArray[np.int32],
    row: int,
    col: int,
    delta: float,
    l_min: float,
    l_max: float,
) -> None:
    """The mirror grid's copy of one cell update (see ``integrate_scan``)."""
    if 0 <= row < lo.shape[0] and 0 <= col < lo.shape[1]:
        lo[row, col] = min(max(lo[row, col] + delta, l_min), l_max)
        stamps[row, col] = 1


#: An empty mirror: ``integrate_scan`` updates its own grid only.
NO_MIRROR_LO = np.zeros((0, 0), dtype=np.float32)
NO_MIRROR_STAMPS = np.zeros((0, 0), dtype=np.int32)


@njit(_SIG, cache=True, nogil=True, boundscheck=False)
def integrate_scan(
    logodds: npt.NDArray[np.float32],
    stamps: npt.NDArray[np.int32],
    tile_stamps: npt.NDArray[np.int32],
    changed: npt.NDArray[np.int64],
    scan_id: int,
    params: npt.NDArray[np.float64],
    angles_rad: npt.NDArray[np.float64],
    ranges_m: npt.NDArray[np.float64],
    hit: npt.NDArray[np.bool_],
    tile_shift: int,
    tiles_x: int,
    mirror_lo: npt.NDArray[np.float32],
    mirror_stamps: npt.NDArray[np.int32],
    mirror_dc: int,
    mirror_dr: int,
) -> tuple[int, int]:
    """Integrate one scan; return (number of changed tiles written to ``changed``, dropped hits).

    Returns ``(-1, i)`` without changing anything when beam i has a range outside
    ``0..MAX_RANGE_M`` or a non-finite angle.

    A hit whose end point is outside the map is dropped (and counted); the part of any ray
    inside the map is still walked, so the free space it saw is kept.

    Mirror (``mirror_lo`` non-empty): a second grid on the same cell lattice whose cell
    ``(c - mirror_dc, r - mirror_dr)`` is this grid's cell ``(c, r)`` (an unrotated submap,
    ``mapping.submaps``) gets the same update of every cell this scan updates here (its own
    clamp of its own value; stamp 1 = observed), so a scan is walked once for both grids.
    Cells outside the mirror are skipped.
    """
    height, width = logodds.shape
    sx = params[P_SX]
    sy = params[P_SY]
    theta = params[P_STHETA]
    inv_res = 1.0 / params[P_RES]
    res = params[P_RES]
    # Sensor position in continuous cell units (cell (c, r) covers [c, c+1) x [r, r+1)).
    gx0 = (sx - params[P_OX]) * inv_res
    gy0 = (sy - params[P_OY]) * inv_res
    l_hit = params[P_LHIT]
    l_miss = params[P_LMISS]
    l_min = params[P_LMIN]
    l_max = params[P_LMAX]
    fade = params[P_FADE]
    hit_stamp = np.int32(2 * scan_id + 1)
    miss_stamp = np.int32(2 * scan_id)
    tile_stamp = np.int32(scan_id)
    n_changed = 0
    dropped = 0
    n = angles_rad.shape[0]
    fw = float(width)
    fh = float(height)
    mh, mw = mirror_lo.shape
    mirror = mh > 0 and mw > 0

    # Reject bad beams before touching the grid (NaN fails every comparison).
    for i in range(n):
        if not (0.0 <= ranges_m[i] <= MAX_RANGE_M and -MAX_ANGLE_RAD <= angles_rad[i] <= MAX_ANGLE_RAD):
            return -1, i

    # Beam end offsets in cell units, computed once (trigonometry dominates short rays).
    ends = np.empty((n, 2))
    for i in range(n):
        a = theta + angles_rad[i]
        r = ranges_m[i] * inv_res
        ends[i, 0] = r * math.cos(a)
        ends[i, 1] = r * math.sin(a)

    # Pass 1: hits. They go first so that a later pass-through of the same cell is ignored.
    for i in range(n):
        if not hit[i]:
            continue
        gx = gx0 + ends[i, 0]
        gy = gy0 + ends[i, 1]
        if not (0.0 <= gx < fw and 0.0 <= gy < fh):
            dropped += 1
            continue
        c = int(gx)
        row = int(gy)
        if stamps[row, c] == hit_stamp:
            continue
        stamps[row, c] = hit_stamp
        delta = l_hit
        if fade > 0.0:
            delta = l_hit / (1.0 + ranges_m[i] / fade)
        v = logodds[row, c] + delta
        logodds[row, c] = min(max(v, l_min), l_max)
        if mirror:
            _mirror(mirror_lo, mirror_stamps, row - mirror_dr, c - mirror_dc, delta, l_min, l_max)
        t = (row >> tile_shift) * tiles_x + (c >> tile_shift)
        if tile_stamps[t] != tile_stamp:
            tile_stamps[t] = tile_stamp
            changed[n_changed, 0] = t % tiles_x
            changed[n_changed, 1] = t // tiles_x
            n_changed += 1

    # Pass 2: free cells along every ray (Bresenham, 8-connected), excluding its end cell.
    for i in range(n):
        r = ranges_m[i]
        dx = ends[i, 0]
        dy = ends[i, 1]
        # Clip the segment (gx0, gy0) + t * (dx, dy), t in [0, 1], to the map (Liang-Barsky),
        # so a sensor or a ray outside the map costs nothing outside it.
        t0 = 0.0
        t1 = 1.0
        ok = True
        bx = gx0 + dx
        by = gy0 + dy
        inside = 0.0 <= gx0 < fw and 0.0 <= gy0 < fh and 0.0 <= bx < fw and 0.0 <= by < fh
        for k in range(0 if inside else 4):
            if k == 0:
                p = -dx
                q = gx0
            elif k == 1:
                p = dx
                q = fw - 1e-9 - gx0
            elif k == 2:
                p = -dy
                q = gy0
            else:
                p = dy
                q = fh - 1e-9 - gy0
            if p == 0.0:
                if q < 0.0:
                    ok = False
                    break
            else:
                u = q / p
                if p < 0.0:
                    if u > t1:
                        ok = False
                        break
                    t0 = max(t0, u)
                else:
                    if u < t0:
                        ok = False
                        break
                    t1 = min(t1, u)
        if not ok:
            continue
        end_inside = t1 >= 1.0
        if inside:
            x = int(gx0)
            y = int(gy0)
            x1 = int(bx)
            y1 = int(by)
        else:
            # After clipping every coordinate is >= 0 up to rounding, so int() is floor().
            x = min(max(int(gx0 + t0 * dx), 0), width - 1)
            y = min(max(int(gy0 + t0 * dy), 0), height - 1)
            x1 = min(max(int(gx0 + t1 * dx), 0), width - 1)
            y1 = min(max(int(gy0 + t1 * dy), 0), height - 1)
        # The cell a beam's range ends in is never cleared (module docstring).
        skip_last = end_inside
        ddx = abs(x1 - x)
        ddy = abs(y1 - y)
        stepx = 1 if x1 >= x else -1
        stepy = 1 if y1 >= y else -1
        err = ddx - ddy
        steps = max(ddx, ddy)
        if skip_last:
            steps -= 1
        # Distance per Bresenham step, for the optional fade.
        step_m = 0.0
        if fade > 0.0 and max(ddx, ddy) > 0:
            step_m = math.hypot(ddx, ddy) * res / max(ddx, ddy)
        s = 0
        while s <= steps:
            st_cell = stamps[y, x]
            if st_cell != hit_stamp and st_cell != miss_stamp:
                stamps[y, x] = miss_stamp
                delta = l_miss
                if fade > 0.0:
                    delta = l_miss / (1.0 + (t0 * r + s * step_m) / fade)
                v = logodds[y, x] + delta
                logodds[y, x] = min(max(v, l_min), l_max)
                if mirror:
                    _mirror(mirror_lo, mirror_stamps, y - mirror_dr, x - mirror_dc, delta, l_min, l_max)
                t = (y >> tile_shift) * tiles_x + (x >> tile_shift)
                if tile_stamps[t] != tile_stamp:
                    tile_stamps[t] = tile_stamp
                    changed[n_changed, 0] = t % tiles_x
                    changed[n_changed, 1] = t // tiles_x
                    n_changed += 1
            s += 1
            e2 = 2 * err
            if e2 > -ddy:
                err -= ddy
                x += stepx
            if e2 < ddx:
                err += ddx
                y += stepy
    return n_changed, dropped
