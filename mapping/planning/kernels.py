"""numba kernels of the planning layer: obstacle inflation and grid search (A*/Dijkstra).

Both work on flat row-major indices (``idx = row * width + col``) and release the GIL, so
the runtime can run them on a worker thread.

Search cost model (the same as scikit-image's ``MCP_Geometric``): moving between two
8-neighbours costs the mean of their two cell costs times the step length in cells (1 or
sqrt 2). A cell with a non-finite cost is impassable, and a diagonal step may not cut the
corner of an impassable cell. The A* heuristic is the octile distance times the cheapest
cell cost (1 in a costmap), so it is admissible and the path is optimal.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np
import numpy.typing as npt

SQRT2 = math.sqrt(2.0)

_DR = np.array([0, 0, 1, -1, 1, 1, -1, -1], dtype=np.int64)
_DC = np.array([1, -1, 0, 0, 1, -1, 1, -1], dtype=np.int64)


@nb.njit(cache=True, nogil=True)
def inflate_distance(
    obstacle: npt.NDArray[np.bool_],
    off_r: npt.NDArray[np.int64],
    off_c: npt.NDArray[np.int64],
    off_d: npt.NDArray[np.float64],
    out: npt.NDArray[np.float64],
) -> None:  # pragma: no cover - compiled
    """``out[r, c]`` = min(out, distance in cells to the nearest obstacle cell within the
    offset disc). Only boundary obstacle cells (a 4-neighbour free or off the map) stamp
    their disc: the nearest obstacle cell of any free cell is always a boundary cell."""
    h, w = obstacle.shape
    n = off_r.shape[0]
    for r in range(h):
        for c in range(w):
            if not obstacle[r, c]:
                continue
            out[r, c] = 0.0
            inner = (
                r > 0
                and r < h - 1
                and c > 0
                and c < w - 1
                and obstacle[r - 1, c]
                and obstacle[r + 1, c]
                and obstacle[r, c - 1]
                and obstacle[r, c + 1]
            )
            if inner:
                continue
            for k in range(n):
                rr = r + off_r[k]
                cc = c + off_c[k]
                if 0 <= rr < h and 0 <= cc < w and off_d[k] < out[rr, cc]:
                    out[rr, cc] = off_d[k]


@nb.njit(cache=True, nogil=True)
def block_min(cost: npt.NDArray[np.float32], k: int) -> npt.NDArray[np.float32]:  # pragma: no cover
    """Coarse grid: the minimum cost of each k x k block (edge blocks may be smaller)."""
    h, w = cost.shape
    ch = (h + k - 1) // k
    cw = (w + k - 1) // k
    out = np.full((ch, cw), np.inf, dtype=np.float32)
    for r in range(h):
        cr = r // k
        for c in range(w):
            v = cost[r, c]
            if v < out[cr, c // k]:
                out[cr, c // k] = v
    return out


@nb.njit(cache=True, nogil=True)
def _push(
    heap_f: npt.NDArray[np.float64], heap_i: npt.NDArray[np.int64], size: int, f: float, i: int
) -> None:  # pragma: no cover - compiled
    k = size
    heap_f[k] = f
    heap_i[k] = i
    while k > 0:
        p = (k - 1) >> 1
        if heap_f[p] <= heap_f[k]:
            break
        heap_f[p], heap_f[k] = heap_f[k], heap_f[p]
        heap_i[p], heap_i[k] = heap_i[k], heap_i[p]
        k = p


@nb.njit(cache=True, nogil=True)
def _pop(
    heap_f: npt.NDArray[np.float64], heap_i: npt.NDArray[np.int64], size: int
) -> int:  # pragma: no cover - compiled
    top = int(heap_i[0])
    last = size - 1
    heap_f[0] = heap_f[last]
    heap_i[0] = heap_i[last]
    k = 0
    while True:
        a = 2 * k + 1
        if a >= last:
            break
        b = a + 1
        m = b if b < last and heap_f[b] < heap_f[a] else a
        if heap_f[k] <= heap_f[m]:
            break
        heap_f[m], heap_f[k] = heap_f[k], heap_f[m]
        heap_i[m], heap_i[k] = heap_i[k], heap_i[m]
        k = m
    return top


@nb.njit(cache=True, nogil=True)
def grid_search(
    cost: npt.NDArray[np.float32],
    start: int,
    goal: int,
    g: npt.NDArray[np.float64],
    parent: npt.NDArray[np.int32],
    band: npt.NDArray[np.uint8],
    max_g: float,
) -> int:  # pragma: no cover - compiled
    """A* from ``start`` to ``goal`` (flat indices), or Dijkstra over everything reachable
    when ``goal < 0``. Fills ``g`` (cost to reach, in cell units; inf where not reached) and
    ``parent`` (-1 at the start and where not reached). Returns the cells expanded.

    ``band``: a uint8 array of ``cost``'s shape, 0 = treat the cell as impassable (the
    corridor of a coarse-to-fine search); a 1 x 1 array means no band. ``max_g``: stop
    once the cheapest open cell costs more (cells beyond stay inf); the return value is
    then negative (minus the cells expanded)."""
    h, w = cost.shape
    flat = cost.ravel()
    use_band = band.size == h * w
    band_flat = band.ravel()
    g[:] = np.inf
    parent[:] = -1
    closed = np.zeros(h * w, dtype=np.bool_)
    cap = 4096
    heap_f = np.empty(cap, dtype=np.float64)
    heap_i = np.empty(cap, dtype=np.int64)
    size = 0
    gr = goal // w
    gc = goal % w
    g[start] = 0.0
    _push(heap_f, heap_i, size, 0.0, start)
    size += 1
    expanded = 0
    while size > 0:
        i = _pop(heap_f, heap_i, size)
        size -= 1
        if closed[i]:
            continue
        if g[i] > max_g:
            return -expanded
        closed[i] = True
        expanded += 1
        if i == goal:
            break
        r = i // w
        c = i % w
        ci = flat[i]
        for k in range(8):
            rr = r + _DR[k]
            cc = c + _DC[k]
            if rr < 0 or rr >= h or cc < 0 or cc >= w:
                continue
            j = rr * w + cc
            cj = flat[j]
            if closed[j] or not math.isfinite(cj):
                continue
            if use_band and band_flat[j] == 0:
                continue
            step = 1.0
            if k >= 4:
                # No corner cutting past an impassable cell.
                if not math.isfinite(flat[r * w + cc]) or not math.isfinite(flat[rr * w + c]):
                    continue
                step = SQRT2
            ng = g[i] + 0.5 * (ci + cj) * step
            if ng < g[j]:
                g[j] = ng
                parent[j] = i
                f = ng
                if goal >= 0:
                    dr = abs(rr - gr)
                    dc = abs(cc - gc)
                    f += (SQRT2 - 1.0) * min(dr, dc) + max(dr, dc)
                if size == heap_f.shape[0]:
                    heap_f = np.concatenate((heap_f, np.empty(size, dtype=np.float64)))
                    heap_i = np.concatenate((heap_i, np.empty(size, dtype=np.int64)))
                _push(heap_f, heap_i, size, f, j)
                size += 1
    return expanded
