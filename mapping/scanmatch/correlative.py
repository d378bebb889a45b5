"""Correlative scan matching (Olson 2009): exhaustive search over a pose window.

The scan is rotated once per candidate heading; translations are whole-cell shifts of the
rotated points, so each candidate costs one table lookup per point. The caller runs it
coarse-to-fine: a wide window with a stride of several cells and coarse heading steps,
then a narrow window at full resolution around the coarse winner. The field's smooth
profile (sigma about one cell) keeps the coarse pass from missing a narrow optimum.

Cost per candidate is the same objective the Gauss-Newton refinement minimises,
``w * sum_i (1 - M(p_i))^2`` plus the prior's Mahalanobis distance, so the discrete
optimum is a sound starting point for refinement.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from mapping.scanmatch.field import F32Array
from mapping.types import FloatArray


@njit(cache=True, nogil=True)  # type: ignore[misc]
def _rotated_cells(
    px: FloatArray, py: FloatArray, theta: float, x0: float, y0: float, ox: float, oy: float, res: float
) -> tuple[FloatArray, FloatArray]:
    c, s = math.cos(theta), math.sin(theta)
    n = px.shape[0]
    fx = np.empty(n)
    fy = np.empty(n)
    for i in range(n):
        fx[i] = (x0 + c * px[i] - s * py[i] - ox) / res
        fy[i] = (y0 + s * px[i] + c * py[i] - oy) / res
    return fx, fy


@njit(cache=True, nogil=True)  # type: ignore[misc]
def search_window(
    field: F32Array,
    ox: float,
    oy: float,
    res: float,
    px: FloatArray,
    py: FloatArray,
    centre_x: float,
    centre_y: float,
    centre_th: float,
    prior_x: float,
    prior_y: float,
    prior_th: float,
    prior_info: FloatArray,
    point_weight: float,
    half_cells: int,
    cell_step: int,
    dthetas: FloatArray,
) -> tuple[float, float, float, float, FloatArray, FloatArray]:
    """Search a square window of whole-cell shifts around ``centre``.

    ``half_cells`` is the window half-width in cells of ``field``; candidates are every
    ``cell_step`` cells. ``dthetas`` are heading offsets (radians) from ``centre_th``.
    The prior term is charged relative to ``prior_*`` with information ``prior_info``.
    Points outside the field score as misses.

    Returns the best (x, y, theta, cost) and, treating ``exp(-cost / 2)`` as the
    posterior over the candidates (Olson 2009, section IV), its mean offset from
    ``centre`` (3,) and its covariance (3, 3). In a corridor the candidates along the
    axis cost the same but for the prior, so the covariance there is the prior's.
    """
    h, w = field.shape
    n = px.shape[0]
    best = (centre_x, centre_y, centre_th, 1e300)
    bx = centre_x - prior_x
    by = centre_y - prior_y
    bt = centre_th - prior_th
    bt = (bt + math.pi) % (2.0 * math.pi) - math.pi
    nsteps = half_cells // cell_step
    # Running moments of exp(-(cost - cmin) / 2), rescaled whenever cmin drops.
    cmin = 1e300
    s0 = 0.0
    s1 = np.zeros(3)
    s2 = np.zeros((3, 3))
    off = np.zeros(3)
    for a in range(dthetas.shape[0]):
        th = centre_th + dthetas[a]
        fx, fy = _rotated_cells(px, py, th, centre_x, centre_y, ox, oy, res)
        ix = np.empty(n, dtype=np.int64)
        iy = np.empty(n, dtype=np.int64)
        for i in range(n):
            ix[i] = math.floor(fx[i])
            iy[i] = math.floor(fy[i])
        for sj in range(-nsteps, nsteps + 1):
            dy_c = sj * cell_step
            for si in range(-nsteps, nsteps + 1):
                dx_c = si * cell_step
                acc = 0.0
                for i in range(n):
                    c = ix[i] + dx_c
                    r = iy[i] + dy_c
                    m = 0.0
                    if 0 <= c < w and 0 <= r < h:
                        m = field[r, c]
                    acc += (1.0 - m) * (1.0 - m)
                ex = bx + dx_c * res
                ey = by + dy_c * res
                et = bt + dthetas[a]
                prior = (
                    prior_info[0, 0] * ex * ex
                    + prior_info[1, 1] * ey * ey
                    + prior_info[2, 2] * et * et
                    + 2.0
                    * (prior_info[0, 1] * ex * ey + prior_info[0, 2] * ex * et + prior_info[1, 2] * ey * et)
                )
                cost = point_weight * acc + prior
                if cost < best[3]:
                    best = (centre_x + dx_c * res, centre_y + dy_c * res, th, cost)
                if cost < cmin:
                    scale = math.exp(-0.5 * (cmin - cost)) if cmin < 1e299 else 0.0
                    s0 *= scale
                    s1 *= scale
                    s2 *= scale
                    cmin = cost
                wgt = math.exp(-0.5 * (cost - cmin))
                off[0] = dx_c * res
                off[1] = dy_c * res
                off[2] = dthetas[a]
                s0 += wgt
                for u in range(3):
                    s1[u] += wgt * off[u]
                    for v in range(3):
                        s2[u, v] += wgt * off[u] * off[v]
    mean = s1 / s0
    cov = s2 / s0
    for u in range(3):
        for v in range(3):
            cov[u, v] -= mean[u] * mean[v]
    return best[0], best[1], best[2], best[3], mean, cov
