"""Branch-and-bound scan matching over a whole window (Hess et al. 2016, section V).

Finds the pose at which a scan's points score highest on a grid, over a translational
window as large as the whole grid and every heading, without trying every candidate:

* The grid is turned into a score in [0, 1] per cell (quantised to 1/255, so every bound
  below is exact integer arithmetic) and into a stack of *max grids*: level ``h`` holds,
  at cell (r, c), the maximum over the ``2^h x 2^h`` block whose lower-left cell is
  (r, c). A candidate at level ``h`` stands for every whole-cell shift inside one such
  block; the sum of level-``h`` lookups under its points bounds the score of all of them.
* Headings are stepped so that the scan's farthest point moves by at most one cell
  between neighbouring headings: ``acos(1 - res^2 / (2 d_max^2))``.
* Depth-first search, best child first; a subtree whose bound cannot beat the best leaf
  found so far is pruned. The result is the exact optimum over the discrete candidates.

The search also returns the runner-up: the best candidate outside the winner's *basin*
(farther than ``basin_xy_m`` in x or y, or ``basin_theta_rad`` in heading). A caller tests
uniqueness with it: in a row of identical rooms the runner-up scores about as well as the
winner, one room away.

``BranchAndBoundGrid`` takes a log-odds or probability array (row 0 = lowest y, cell
(0, 0)'s lower-left corner at ``origin_m``, as in ``OccupancyGrid``) or a likelihood field
that is already a score; points are hits in the robot frame, metres, shape (N, 2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt
from numba import njit
from scipy import ndimage

from mapping.types import FloatArray, Pose2D

U8Array = npt.NDArray[np.uint8]
I64Array = npt.NDArray[np.int64]
GridKind = Literal["probability", "log_odds", "score"]


@dataclass(frozen=True, slots=True)
class GlobalMatch:
    """The result of one branch-and-bound search.

    ``pose`` is T_world_robot of the best candidate and ``score`` its mean cell score
    under the points (0..1). ``runner_up`` / ``runner_up_score`` are the best candidate
    outside the winner's basin (None / 0.0 when there is none above ``min_score``).
    ``candidates_scored`` counts bound and leaf evaluations (the work done).
    """

    pose: Pose2D
    score: float
    runner_up: Pose2D | None
    runner_up_score: float
    candidates_scored: int

    @property
    def uniqueness(self) -> float:
        """``1 - runner_up_score / score``: 0 when a second basin fits as well, 1 when
        nothing else fits at all."""
        if self.score <= 0.0:
            return 0.0
        return 1.0 - self.runner_up_score / self.score


@njit(cache=True, nogil=True)  # type: ignore[misc]
def _max_levels(base: U8Array, levels: int, pad: int) -> U8Array:
    """Stack of max grids over ``base`` padded by ``pad`` zero cells on the low sides."""
    h, w = base.shape
    hp, wp = h + pad, w + pad
    out = np.zeros((levels, hp, wp), dtype=np.uint8)
    out[0, pad:, pad:] = base
    for lev in range(1, levels):
        half = 1 << (lev - 1)
        for r in range(hp):
            r2 = r + half
            for c in range(wp):
                c2 = c + half
                m = out[lev - 1, r, c]
                if c2 < wp and out[lev - 1, r, c2] > m:
                    m = out[lev - 1, r, c2]
                if r2 < hp:
                    if out[lev - 1, r2, c] > m:
                        m = out[lev - 1, r2, c]
                    if c2 < wp and out[lev - 1, r2, c2] > m:
                        m = out[lev - 1, r2, c2]
                out[lev, r, c] = m
    return out


@njit(cache=True, nogil=True)  # type: ignore[misc]
def _score(grids: U8Array, lev: int, ix: I64Array, iy: I64Array, a: int, dx: int, dy: int) -> int:
    hp, wp = grids.shape[1], grids.shape[2]
    total = 0
    for i in range(ix.shape[1]):
        c = ix[a, i] + dx
        r = iy[a, i] + dy
        if 0 <= c < wp and 0 <= r < hp:
            total += grids[lev, r, c]
    return total


@njit(cache=True, nogil=True)  # type: ignore[misc]
def _search(
    grids: U8Array,
    ix: I64Array,
    iy: I64Array,
    angles: FloatArray,
    wx: int,
    wy: int,
    floor_sum: int,
    excl_dx: int,
    excl_dy: int,
    excl_a: int,
    excl_cells: int,
    excl_theta: float,
) -> tuple[int, int, int, int, int]:
    """Best leaf (angle index, dx, dy, sum) with sum > ``floor_sum``; angle index -1 if none.

    When ``excl_a >= 0``, leaves within ``excl_cells`` cells (Chebyshev) of
    (``excl_dx``, ``excl_dy``) and ``excl_theta`` of ``angles[excl_a]`` are not candidates.
    """
    levels = grids.shape[0]
    top = levels - 1
    step = 1 << top
    na = angles.shape[0]
    nx = (2 * wx) // step + 1
    ny = (2 * wy) // step + 1
    n0 = na * nx * ny
    cap = n0 + 4 * levels + 8
    s_a = np.empty(cap, dtype=np.int64)
    s_x = np.empty(cap, dtype=np.int64)
    s_y = np.empty(cap, dtype=np.int64)
    s_l = np.empty(cap, dtype=np.int64)
    s_v = np.empty(cap, dtype=np.int64)
    vals = np.empty(n0, dtype=np.int64)
    k = 0
    scored = 0
    for a in range(na):
        for jy in range(ny):
            for jx in range(nx):
                vals[k] = _score(grids, top, ix, iy, a, -wx + jx * step, -wy + jy * step)
                k += 1
    scored += n0
    # Push the top level in ascending order, so the best candidate is popped first.
    order = np.argsort(vals, kind="mergesort")
    sp = 0
    for q in range(n0):
        idx = order[q]
        a = idx // (nx * ny)
        rest = idx % (nx * ny)
        s_a[sp] = a
        s_x[sp] = -wx + (rest % nx) * step
        s_y[sp] = -wy + (rest // nx) * step
        s_l[sp] = top
        s_v[sp] = vals[idx]
        sp += 1
    best_a, best_x, best_y, best_v = -1, 0, 0, floor_sum
    cv = np.empty(4, dtype=np.int64)
    cx = np.empty(4, dtype=np.int64)
    cy = np.empty(4, dtype=np.int64)
    while sp > 0:
        sp -= 1
        a, x0, y0, lev, v = s_a[sp], s_x[sp], s_y[sp], s_l[sp], s_v[sp]
        if v <= best_v:
            continue
        excl_angle = False
        if excl_a >= 0:
            d = (angles[a] - angles[excl_a] + math.pi) % (2.0 * math.pi) - math.pi
            excl_angle = abs(d) < excl_theta
        size = 1 << lev
        # The whole block inside the excluded box: none of its leaves is a candidate.
        if (
            excl_angle
            and x0 > excl_dx - excl_cells
            and x0 + size - 1 < excl_dx + excl_cells
            and y0 > excl_dy - excl_cells
            and y0 + size - 1 < excl_dy + excl_cells
        ):
            continue
        if lev == 0:
            best_a, best_x, best_y, best_v = a, x0, y0, v
            continue
        half = size >> 1
        m = 0
        for qy in range(2):
            for qx in range(2):
                x = x0 + qx * half
                y = y0 + qy * half
                if x > wx or y > wy:
                    continue
                cx[m] = x
                cy[m] = y
                cv[m] = _score(grids, lev - 1, ix, iy, a, x, y)
                m += 1
        scored += m
        # Ascending insertion sort of the (at most four) children, then push.
        for p in range(1, m):
            tv, tx, ty = cv[p], cx[p], cy[p]
            q = p - 1
            while q >= 0 and cv[q] > tv:
                cv[q + 1], cx[q + 1], cy[q + 1] = cv[q], cx[q], cy[q]
                q -= 1
            cv[q + 1], cx[q + 1], cy[q + 1] = tv, tx, ty
        for p in range(m):
            if cv[p] > best_v:
                s_a[sp], s_x[sp], s_y[sp], s_l[sp], s_v[sp] = a, cx[p], cy[p], lev - 1, cv[p]
                sp += 1
    return best_a, best_x, best_y, best_v, scored


def grid_scores(
    values: npt.ArrayLike,
    resolution_m: float,
    kind: GridKind = "probability",
    occupied_probability: float = 0.65,
    sigma_m: float | None = None,
) -> FloatArray:
    """Per-cell score in [0, 1] that the search maximises.

    ``score`` values are used as they are (clipped). For ``probability`` and ``log_odds``
    the occupied cells (probability at least ``occupied_probability``; unknown and free
    cells are not) are blurred into a likelihood field ``exp(-d^2 / (2 sigma^2))`` of
    the distance ``d`` to the nearest occupied cell (``sigma_m`` defaults to one cell),
    so a point a few centimetres off a wall still counts. NaN cells count as unknown.
    """
    arr = np.asarray(values, dtype=np.float64)
    if arr.ndim != 2 or arr.size == 0:
        raise ValueError(f"grid must be a non-empty 2-D array, got shape {arr.shape}")
    arr = np.where(np.isfinite(arr), arr, 0.0 if kind == "log_odds" else 0.5)
    if kind == "score":
        out: FloatArray = np.clip(arr, 0.0, 1.0)
        return out
    if kind == "log_odds":
        prob = 1.0 / (1.0 + np.exp(-np.clip(arr, -50.0, 50.0)))
    elif kind == "probability":
        prob = arr
    else:
        raise ValueError(f"unknown grid kind {kind!r} (probability, log_odds or score)")
    occupied = prob >= occupied_probability
    if not occupied.any():
        return np.zeros(arr.shape)
    sigma = resolution_m if sigma_m is None else sigma_m
    dist_m = ndimage.distance_transform_edt(~occupied) * resolution_m
    field: FloatArray = np.exp(-(dist_m**2) / (2.0 * sigma * sigma))
    field[dist_m > 3.0 * sigma] = 0.0
    return field


def angular_step_rad(max_range_m: float, resolution_m: float) -> float:
    """The heading step at which a point ``max_range_m`` away moves by one cell."""
    if max_range_m <= resolution_m:
        return math.pi / 4.0
    return math.acos(1.0 - resolution_m**2 / (2.0 * max_range_m**2))


class BranchAndBoundGrid:
    """A grid prepared for branch-and-bound search (the max grids are built once).

    Args:
        values: 2-D array; see :func:`grid_scores` for ``kind``.
        resolution_m: cell size.
        origin_m: world (x, y) of cell (0, 0)'s lower-left corner.
        kind: ``probability`` (0..1), ``log_odds`` or ``score`` (a likelihood field).
        levels: max-grid levels (the coarsest block is ``2^(levels-1)`` cells).
        occupied_probability / sigma_m: passed to :func:`grid_scores`.

    Raises:
        ValueError: bad shape, resolution, kind or level count.
    """

    def __init__(
        self,
        values: npt.ArrayLike,
        resolution_m: float,
        origin_m: tuple[float, float],
        *,
        kind: GridKind = "probability",
        levels: int = 7,
        occupied_probability: float = 0.65,
        sigma_m: float | None = None,
    ) -> None:
        if not (math.isfinite(resolution_m) and resolution_m > 0.0):
            raise ValueError(f"resolution_m must be positive, got {resolution_m!r}")
        if not 1 <= levels <= 12:
            raise ValueError(f"levels must be 1..12, got {levels!r}")
        score = grid_scores(values, resolution_m, kind, occupied_probability, sigma_m)
        self.resolution_m = float(resolution_m)
        self.origin_x_m = float(origin_m[0])
        self.origin_y_m = float(origin_m[1])
        self.height, self.width = score.shape
        self.levels = int(levels)
        self._pad = 1 << (self.levels - 1)
        base = np.ascontiguousarray(np.round(score * 255.0), dtype=np.uint8)
        self._grids: U8Array = _max_levels(base, self.levels, self._pad)

    @property
    def nbytes(self) -> int:
        return int(self._grids.nbytes)

    def centre(self) -> tuple[float, float]:
        """World (x, y) of the grid's centre."""
        return (
            self.origin_x_m + 0.5 * self.width * self.resolution_m,
            self.origin_y_m + 0.5 * self.height * self.resolution_m,
        )

    def mean_score(self, pose: Pose2D, points: FloatArray) -> float:
        """Mean cell score (0..1) under robot-frame ``points`` placed at ``pose``."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        if pts.shape[0] == 0:
            return 0.0
        c, s = math.cos(pose.theta_rad), math.sin(pose.theta_rad)
        wx = pose.x_m + c * pts[:, 0] - s * pts[:, 1]
        wy = pose.y_m + s * pts[:, 0] + c * pts[:, 1]
        col = np.floor((wx - self.origin_x_m) / self.resolution_m).astype(np.int64)
        row = np.floor((wy - self.origin_y_m) / self.resolution_m).astype(np.int64)
        ok = (col >= 0) & (col < self.width) & (row >= 0) & (row < self.height)
        total = int(self._grids[0, row[ok] + self._pad, col[ok] + self._pad].astype(np.int64).sum())
        return total / (255.0 * pts.shape[0])

    def search(
        self,
        points: FloatArray,
        centre: Pose2D | None = None,
        window_xy_m: float | None = None,
        window_theta_rad: float = math.pi,
        *,
        min_score: float = 0.0,
        basin_xy_m: float = 1.0,
        basin_theta_rad: float = math.radians(20.0),
        runner_up: bool = True,
        runner_up_min_fraction: float = 0.0,
        theta_step_rad: float | None = None,
    ) -> GlobalMatch | None:
        """Best pose of robot-frame ``points`` on the grid, and the runner-up.

        The window is ``centre`` +- ``window_xy_m`` in x and y and +- ``window_theta_rad``
        in heading (``pi``: every heading). Without ``centre`` the whole grid is searched:
        the window is centred on the grid and covers it, at every heading.
        Returns None when no candidate scores above ``min_score`` (or no points).
        A runner-up is only looked for down to ``runner_up_min_fraction`` of the winner's
        score (a caller that only asks "is anything else nearly as good?" saves work).
        The heading step defaults to :func:`angular_step_rad` of the farthest point.

        Raises:
            ValueError: a window or basin that is negative or not finite.
        """
        for name, v in (("window_theta_rad", window_theta_rad), ("basin_xy_m", basin_xy_m)):
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} must be a finite non-negative number, got {v!r}")
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        n = pts.shape[0]
        if n == 0:
            return None
        res = self.resolution_m
        if centre is None:
            cx, cy = self.centre()
            centre = Pose2D(cx, cy, 0.0)
            half_x = 0.5 * self.width * res
            half_y = 0.5 * self.height * res
            window_theta_rad = math.pi
        else:
            if window_xy_m is None:
                raise ValueError("window_xy_m is needed with a centre")
            if not (math.isfinite(window_xy_m) and window_xy_m >= 0.0):
                raise ValueError(f"window_xy_m must be a finite non-negative number, got {window_xy_m!r}")
            half_x = half_y = window_xy_m
        wx = round(half_x / res)
        wy = round(half_y / res)
        reach = float(np.max(np.hypot(pts[:, 0], pts[:, 1])))
        dth = angular_step_rad(reach, res) if theta_step_rad is None else theta_step_rad
        if not (math.isfinite(dth) and dth > 0.0):
            raise ValueError(f"theta_step_rad must be positive, got {theta_step_rad!r}")
        if window_theta_rad >= math.pi:
            na = math.ceil(2.0 * math.pi / dth)
            angles = centre.theta_rad + np.arange(na, dtype=np.float64) * (2.0 * math.pi / na)
        else:
            k = math.ceil(window_theta_rad / dth)
            angles = centre.theta_rad + np.arange(-k, k + 1, dtype=np.float64) * dth
        # Cell indices (padded grid) of every point at every heading, at the window centre.
        c, s = np.cos(angles)[:, None], np.sin(angles)[:, None]
        px, py = pts[None, :, 0], pts[None, :, 1]
        fx = (centre.x_m + c * px - s * py - self.origin_x_m) / res
        fy = (centre.y_m + s * px + c * py - self.origin_y_m) / res
        ix = np.ascontiguousarray(np.floor(fx).astype(np.int64) + self._pad)
        iy = np.ascontiguousarray(np.floor(fy).astype(np.int64) + self._pad)
        floor_sum = max(-1, math.ceil(min_score * 255.0 * n) - 1)
        a, bx, by, bv, scored = _search(self._grids, ix, iy, angles, wx, wy, floor_sum, 0, 0, -1, 0, 0.0)
        if a < 0:
            return None

        def pose_of(ai: int, dx: int, dy: int) -> Pose2D:
            th = math.atan2(math.sin(angles[ai]), math.cos(angles[ai]))
            return Pose2D(centre.x_m + dx * res, centre.y_m + dy * res, th)

        second: Pose2D | None = None
        second_score = 0.0
        if runner_up:
            cells = max(1, math.ceil(basin_xy_m / res))
            floor2 = max(floor_sum, math.ceil(runner_up_min_fraction * bv) - 1)
            a2, x2, y2, v2, scored2 = _search(
                self._grids, ix, iy, angles, wx, wy, floor2, bx, by, a, cells, basin_theta_rad
            )
            scored += scored2
            if a2 >= 0:
                second = pose_of(a2, x2, y2)
                second_score = v2 / (255.0 * n)
        return GlobalMatch(pose_of(a, bx, by), bv / (255.0 * n), second, second_score, scored)
