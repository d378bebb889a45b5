"""Gauss-Newton refinement of a scan pose on the smooth likelihood field (Hector SLAM).

Minimises ``w * sum_i (1 - M(T p_i))^2 + (x - x_prior)^T P (x - x_prior)`` over the pose
``x = (x, y, theta)``, where ``M`` is the bilinearly interpolated field, ``p_i`` the scan
points in the robot frame and ``P`` the prior's information matrix. The prior term is what
makes the estimate lean on odometry where the scan says nothing (along a corridor): there
the scan's Hessian has a near-null direction and only ``P`` constrains it. The returned
Hessian is the information of the estimate; its inverse is the covariance.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from mapping.scanmatch.field import F32Array
from mapping.types import FloatArray


@njit(cache=True, nogil=True)  # type: ignore[misc]
def _interp(field: F32Array, fx: float, fy: float) -> tuple[float, float, float]:
    """Value and gradient (per cell) of the field at fractional cell coords (centres at +0.5)."""
    h, w = field.shape
    gx = fx - 0.5
    gy = fy - 0.5
    c0 = math.floor(gx)
    r0 = math.floor(gy)
    if c0 < 0 or r0 < 0 or c0 + 1 >= w or r0 + 1 >= h:
        return 0.0, 0.0, 0.0
    tx = gx - c0
    ty = gy - r0
    v00 = field[r0, c0]
    v10 = field[r0, c0 + 1]
    v01 = field[r0 + 1, c0]
    v11 = field[r0 + 1, c0 + 1]
    v = (1 - ty) * ((1 - tx) * v00 + tx * v10) + ty * ((1 - tx) * v01 + tx * v11)
    dx = (1 - ty) * (v10 - v00) + ty * (v11 - v01)
    dy = (1 - tx) * (v01 - v00) + tx * (v11 - v10)
    return v, dx, dy


@njit(cache=True, nogil=True)  # type: ignore[misc]
def normal_equations(
    field: F32Array,
    ox: float,
    oy: float,
    res: float,
    px: FloatArray,
    py: FloatArray,
    x: float,
    y: float,
    th: float,
) -> tuple[FloatArray, FloatArray, float, int]:
    """Scan-only ``J^T J``, ``J^T r`` and ``sum r^2`` at a pose; also how many points hit."""
    hess = np.zeros((3, 3))
    grad = np.zeros(3)
    cost = 0.0
    used = 0
    c, s = math.cos(th), math.sin(th)
    inv_res = 1.0 / res
    for i in range(px.shape[0]):
        wx = x + c * px[i] - s * py[i]
        wy = y + s * px[i] + c * py[i]
        v, dvx, dvy = _interp(field, (wx - ox) * inv_res, (wy - oy) * inv_res)
        r = 1.0 - v
        cost += r * r
        if v > 0.0:
            used += 1
        # d(1 - M)/dpose, with the field gradient converted from per-cell to per-metre.
        gxm = -dvx * inv_res
        gym = -dvy * inv_res
        j0 = gxm
        j1 = gym
        j2 = gxm * (-s * px[i] - c * py[i]) + gym * (c * px[i] - s * py[i])
        hess[0, 0] += j0 * j0
        hess[0, 1] += j0 * j1
        hess[0, 2] += j0 * j2
        hess[1, 1] += j1 * j1
        hess[1, 2] += j1 * j2
        hess[2, 2] += j2 * j2
        grad[0] += j0 * r
        grad[1] += j1 * r
        grad[2] += j2 * r
    hess[1, 0] = hess[0, 1]
    hess[2, 0] = hess[0, 2]
    hess[2, 1] = hess[1, 2]
    return hess, grad, cost, used


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def refine(
    field: F32Array,
    origin_x_m: float,
    origin_y_m: float,
    resolution_m: float,
    px: FloatArray,
    py: FloatArray,
    start: FloatArray,
    prior: FloatArray,
    prior_info: FloatArray,
    point_weight: float,
    iterations: int = 10,
) -> tuple[FloatArray, FloatArray, int]:
    """Refine ``start`` (x, y, theta); returns (pose, information matrix, points on the map).

    Levenberg-style damping keeps a step only if it lowers the total cost, so a poor start
    never makes the estimate worse than where it began.
    """
    pose = np.asarray(start, dtype=np.float64).copy()

    def total(p: FloatArray) -> tuple[float, FloatArray, FloatArray, int]:
        h, g, c, used = normal_equations(
            field, origin_x_m, origin_y_m, resolution_m, px, py, p[0], p[1], p[2]
        )
        e = p - prior
        e[2] = _wrap(e[2])
        hp = point_weight * h + prior_info
        gp = point_weight * g + prior_info @ e
        return point_weight * c + float(e @ prior_info @ e), hp, gp, used

    cost, hess, grad, used = total(pose)
    damping = 1e-3
    for _ in range(iterations):
        scale = np.diag(np.diag(hess)) + 1e-9 * np.eye(3)
        try:
            step = -np.linalg.solve(hess + damping * scale, grad)
        except np.linalg.LinAlgError:
            break
        cand = pose + step
        cand[2] = _wrap(cand[2])
        c_cost, c_hess, c_grad, c_used = total(cand)
        if c_cost < cost:
            pose, cost, hess, grad, used = cand, c_cost, c_hess, c_grad, c_used
            damping = max(damping * 0.3, 1e-6)
            if abs(step[0]) < 1e-4 and abs(step[1]) < 1e-4 and abs(step[2]) < 1e-5:
                break
        else:
            damping *= 10.0
            if damping > 1e4:
                break
    return pose, hess, used
