"""Scan-to-map matcher: correlative search, then Gauss-Newton, fused with the prior.

Call order: ``match(points, prior, prior_cov)`` against the map built so far, then
``insert(pose, points)`` with the pose you accept. ``points`` are hits in the robot frame
(metres, shape (N, 2)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mapping.scanmatch.config import ScanMatchConfig
from mapping.scanmatch.correlative import search_window
from mapping.scanmatch.field import LikelihoodField
from mapping.scanmatch.gauss_newton import refine
from mapping.types import FloatArray, Pose2D


@dataclass(frozen=True, slots=True)
class MatchResult:
    """Outcome of one match.

    ``pose`` is T_world_robot; ``covariance`` is 3x3 over (x_m, y_m, theta_rad) and
    includes the prior (so it never exceeds the prior's). ``matched`` is False when the
    scan had too few usable points or the map was empty: then ``pose`` is the prior.
    ``overlap`` is the fraction of points that landed on mapped cells; ``mean_score`` the
    mean field value (0..1) under the points at ``pose``: near 1 when every point lies on
    a mapped wall.
    """

    pose: Pose2D
    covariance: FloatArray
    matched: bool
    overlap: float
    mean_score: float = 0.0


def _pose_array(p: Pose2D) -> FloatArray:
    return np.array([p.x_m, p.y_m, p.theta_rad], dtype=np.float64)


class ScanMatcher:
    """Matches scans against its own likelihood field of every inserted scan."""

    def __init__(self, config: ScanMatchConfig) -> None:
        self.config = config
        self.field: LikelihoodField | None = None
        self.scans_inserted = 0

    def _field_for(self, near: Pose2D) -> LikelihoodField:
        if self.field is None:
            self.field = LikelihoodField(
                self.config.resolution_m, self.config.sigma_m, centre=(near.x_m, near.y_m)
            )
        return self.field

    def point_weight(self, n_points: int) -> float:
        """Weight of one point's squared residual: 1/sigma^2, shared by the effective count."""
        cfg = self.config
        share = min(1.0, cfg.effective_points / max(n_points, 1))
        return share / (cfg.point_sigma * cfg.point_sigma)

    def match(
        self,
        points: FloatArray,
        prior: Pose2D,
        prior_cov: FloatArray,
        search_xy_m: float | None = None,
        search_theta_rad: float | None = None,
    ) -> MatchResult:
        """Match robot-frame ``points`` near ``prior`` (with covariance ``prior_cov``).

        The search window defaults to the configured one; loop closure passes a wider one.
        """
        cfg = self.config
        xy_m = cfg.search_xy_m if search_xy_m is None else search_xy_m
        theta_rad = cfg.search_theta_rad if search_theta_rad is None else search_theta_rad
        prior_cov = np.asarray(prior_cov, dtype=np.float64)
        if self.field is None or self.scans_inserted == 0 or points.shape[0] < cfg.min_points:
            return MatchResult(prior, prior_cov, False, 0.0)
        field = self.field
        px = np.ascontiguousarray(points[:, 0], dtype=np.float64)
        py = np.ascontiguousarray(points[:, 1], dtype=np.float64)
        info: FloatArray = np.asarray(np.linalg.inv(prior_cov), dtype=np.float64)
        wpt = self.point_weight(px.size)
        args = (field.values, field.origin_x_m, field.origin_y_m, field.resolution_m, px, py)

        half = max(1, round(xy_m / cfg.resolution_m))
        n_coarse = max(0, int(theta_rad / cfg.coarse_theta_step_rad))
        dth = np.arange(-n_coarse, n_coarse + 1, dtype=np.float64) * cfg.coarse_theta_step_rad
        pr = (prior.x_m, prior.y_m, prior.theta_rad)
        step_c = cfg.coarse_step_cells * cfg.resolution_m
        bx, by, bth, _, mean_c, cov_c = search_window(
            *args, *pr, *pr, info, wpt, half, cfg.coarse_step_cells, dth
        )
        # Fine pass around the coarse winner: one coarse stride each way at single-cell
        # steps, fine headings across one coarse heading step each way.
        n_fine = max(1, math.ceil(cfg.coarse_theta_step_rad / cfg.fine_theta_step_rad))
        dth_f = np.arange(-n_fine, n_fine + 1, dtype=np.float64) * cfg.fine_theta_step_rad
        fx, fy, fth, _, _, cov_f = search_window(
            *args, bx, by, bth, *pr, info, wpt, cfg.coarse_step_cells, 1, dth_f
        )
        start = np.array([fx, fy, fth])
        pose, _, used = refine(*args, start, _pose_array(prior), info, wpt, iterations=cfg.gn_iterations)

        # Covariance from the sampled posterior (Olson 2009), not from the Gauss-Newton
        # Hessian: at a wall the field peaks, so its gradient (and J^T J) vanishes exactly
        # where the match is best. The coarse window sees ambiguity (corridors); when it
        # says the peak is sharper than its own stride, the fine window measures it. The
        # quantisation term keeps a sampled peak from collapsing to zero width.
        quant_c = np.diag([step_c**2 / 12.0, step_c**2 / 12.0, cfg.coarse_theta_step_rad**2 / 12.0])
        quant_f = np.diag([cfg.resolution_m**2 / 12.0] * 2 + [cfg.fine_theta_step_rad**2 / 12.0])
        ambiguous = float(np.max(np.linalg.eigvalsh(cov_c[:2, :2]))) > 0.25 * step_c**2
        cov = cov_c + quant_c if ambiguous else cov_f + quant_f
        cov = 0.5 * (cov + cov.T)
        if ambiguous:
            # Along the ambiguous directions trust the posterior mean (it leans on the
            # prior), across them the refined optimum: a per-direction blend.
            post = np.array([pr[0] + mean_c[0], pr[1] + mean_c[1]])
            evals, evecs = np.linalg.eigh(cov_c[:2, :2])
            alpha = evals / (evals + step_c**2)
            gain = evecs @ np.diag(alpha) @ evecs.T
            pose[:2] = pose[:2] + gain @ (post - pose[:2])
        result_pose = Pose2D(float(pose[0]), float(pose[1]), float(pose[2]))
        score = field.mean_value(*_transform(result_pose, points))
        return MatchResult(result_pose, cov, True, used / px.size, score)

    def insert(self, pose: Pose2D, points: FloatArray) -> None:
        """Add robot-frame ``points`` seen from ``pose`` to the field."""
        if points.shape[0] == 0:
            return
        field = self._field_for(pose)
        field.add_points(*_transform(pose, points))
        self.scans_inserted += 1


def _transform(pose: Pose2D, points: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Robot-frame points (N, 2) to world x and y arrays."""
    c, s = math.cos(pose.theta_rad), math.sin(pose.theta_rad)
    return (
        pose.x_m + c * points[:, 0] - s * points[:, 1],
        pose.y_m + s * points[:, 0] + c * points[:, 1],
    )
