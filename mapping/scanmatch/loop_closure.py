"""Loop-closure search: a wide branch-and-bound search over an old submap, checked.

The keyframe's scan is searched over the whole window (``loop_search_xy_m`` either way,
``loop_search_theta_rad`` either way; pi = every heading) on the submap's likelihood field
with :class:`~mapping.scanmatch.global_search.BranchAndBoundGrid`, so a revisit is found
however far the estimate has drifted within that window. A wide search also finds wrong
matches (a row of identical rooms, a long corridor), so the optimum is accepted only when
it is *unique*: the best candidate in any other basin (farther than ``loop_basin_m`` or
``loop_basin_rad``) must score clearly lower, by ``loop_min_uniqueness`` of the winner's
score. The winner is then refined by the correlative + Gauss-Newton matcher for a
sub-cell pose and its covariance, which must agree with it and be well constrained.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mapping.scanmatch.config import ScanMatchConfig
from mapping.scanmatch.field import LikelihoodField
from mapping.scanmatch.global_search import BranchAndBoundGrid, angular_step_rad
from mapping.scanmatch.matcher import MatchResult, ScanMatcher
from mapping.types import FloatArray, Pose2D, wrap_angle


@dataclass(frozen=True, slots=True)
class LoopSearch:
    """Outcome of one loop search: ``match`` is set only when every check passed;
    ``reason`` says which check refused it otherwise (for counters and tests)."""

    match: MatchResult | None
    reason: str
    score: float = 0.0
    uniqueness: float = 0.0


def _crop(field: LikelihoodField, centre: Pose2D, half_m: float) -> tuple[FloatArray, tuple[float, float]]:
    """The field's mapped cells within ``half_m`` of ``centre``, so the max grids are built
    over the searched area that holds walls only."""
    res = field.resolution_m
    rows = np.flatnonzero(field.values.any(axis=1))
    cols = np.flatnonzero(field.values.any(axis=0))
    if rows.size == 0:
        return np.zeros((1, 1)), (field.origin_x_m, field.origin_y_m)
    c0 = max(int(cols[0]), math.floor((centre.x_m - half_m - field.origin_x_m) / res))
    r0 = max(int(rows[0]), math.floor((centre.y_m - half_m - field.origin_y_m) / res))
    c1 = min(int(cols[-1]) + 1, math.ceil((centre.x_m + half_m - field.origin_x_m) / res))
    r1 = min(int(rows[-1]) + 1, math.ceil((centre.y_m + half_m - field.origin_y_m) / res))
    if c1 <= c0 or r1 <= r0:
        return np.zeros((1, 1)), (field.origin_x_m, field.origin_y_m)
    values: FloatArray = np.asarray(field.values[r0:r1, c0:c1], dtype=np.float64)
    return values, (field.origin_x_m + c0 * res, field.origin_y_m + r0 * res)


def search_loop(
    config: ScanMatchConfig, submap: ScanMatcher, points: FloatArray, guess: Pose2D
) -> LoopSearch:
    """Search ``points`` (robot frame, already subsampled) on ``submap`` around ``guess``."""
    cfg = config
    field = submap.field
    if field is None or points.shape[0] < cfg.min_points:
        return LoopSearch(None, "empty")
    ranges = np.hypot(points[:, 0], points[:, 1])
    reach = float(ranges.max())
    values, origin = _crop(field, guess, cfg.loop_search_xy_m + reach)
    # The wide search runs on a coarser copy (each cell the max of the fine cells it
    # covers, so no wall is lost): a quarter of the translations and half the headings.
    # The refinement below restores the fine resolution.
    f = max(1, round(cfg.loop_search_resolution_m / field.resolution_m))
    if f > 1:
        h, w = values.shape
        padded = np.zeros((-(-h // f) * f, -(-w // f) * f))
        padded[:h, :w] = values
        values = padded.reshape(padded.shape[0] // f, f, padded.shape[1] // f, f).max(axis=(1, 3))
    grid = BranchAndBoundGrid(values, f * field.resolution_m, origin, kind="score")
    found = grid.search(
        points,
        guess,
        cfg.loop_search_xy_m,
        cfg.loop_search_theta_rad,
        min_score=cfg.loop_min_score,
        basin_xy_m=cfg.loop_basin_m,
        basin_theta_rad=cfg.loop_basin_rad,
        runner_up_min_fraction=1.0 - cfg.loop_min_uniqueness,
        # The heading step moves the 90th-percentile point by one (coarse) cell: a few far
        # outliers would otherwise multiply the headings searched, and the blurred,
        # max-pooled field tolerates those moving a little more.
        theta_step_rad=angular_step_rad(float(np.quantile(ranges, 0.9)), f * field.resolution_m),
    )
    if found is None:
        return LoopSearch(None, "score")
    if found.uniqueness < cfg.loop_min_uniqueness:
        return LoopSearch(None, "ambiguous", found.score, found.uniqueness)
    # Sub-cell refinement around the winner: a window of a few cells and heading steps,
    # with a prior too wide to pull.
    wide = np.diag([cfg.loop_search_xy_m**2, cfg.loop_search_xy_m**2, cfg.loop_search_theta_rad**2]) * 100.0
    result = submap.match(
        points,
        found.pose,
        wide,
        max(2.0 * cfg.coarse_step_cells * cfg.resolution_m, 2.0 * f * cfg.resolution_m),
        cfg.coarse_theta_step_rad,
    )
    if not result.matched or result.mean_score < cfg.loop_min_score:
        return LoopSearch(None, "score", found.score, found.uniqueness)
    moved = math.hypot(result.pose.x_m - found.pose.x_m, result.pose.y_m - found.pose.y_m)
    turned = abs(wrap_angle(result.pose.theta_rad - found.pose.theta_rad))
    if moved > 0.5 * cfg.loop_basin_m or turned > 0.5 * cfg.loop_basin_rad:
        return LoopSearch(None, "refine", found.score, found.uniqueness)
    sxy = math.sqrt(max(np.linalg.eigvalsh(result.covariance[:2, :2])))
    if sxy > cfg.loop_max_sigma_m:
        return LoopSearch(None, "sigma", found.score, found.uniqueness)
    return LoopSearch(result, "ok", found.score, found.uniqueness)
