"""Incremental pose tracking: odometry increments as the prior, scan-to-map matches on top.

``ScanMatchTracker.step(odometry_pose, points)`` takes the inner estimator's pose at the
scan (any frame with consistent increments: raw odometry, odometry + compass) and the
scan's hits in the robot frame, and returns the corrected T_world_robot with its
covariance. The world frame is the odometry frame at the first scan.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mapping.scanmatch.config import ScanMatchConfig
from mapping.scanmatch.matcher import MatchResult, ScanMatcher
from mapping.types import FloatArray, Pose2D


@dataclass(frozen=True, slots=True)
class TrackStep:
    """One tracked scan: the accepted pose, its 3x3 covariance and the raw match."""

    stamp_ns: int
    pose: Pose2D
    covariance: FloatArray
    match: MatchResult


def motion_covariance(cfg: ScanMatchConfig, delta: Pose2D) -> FloatArray:
    """Covariance (robot frame of the earlier pose) of an odometry increment ``delta``."""
    dist = math.hypot(delta.x_m, delta.y_m)
    s_xy = cfg.odom_xy_min_m + cfg.odom_xy_per_m * dist
    s_th = (
        cfg.odom_theta_min_rad + cfg.odom_theta_per_rad * abs(delta.theta_rad) + cfg.odom_theta_per_m * dist
    )
    return np.diag([s_xy * s_xy, s_xy * s_xy, s_th * s_th])


def rotate_covariance(cov: FloatArray, theta_rad: float) -> FloatArray:
    """Express a robot-frame (x, y, theta) covariance in a frame rotated by ``theta_rad``."""
    c, s = math.cos(theta_rad), math.sin(theta_rad)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    out: FloatArray = rot @ cov @ rot.T
    return out


class ScanMatchTracker:
    """Odometry-prior scan-to-map tracking (see module docstring)."""

    def __init__(self, config: ScanMatchConfig) -> None:
        self.config = config
        self.matcher = ScanMatcher(config)
        self._last_odom: Pose2D | None = None
        self._pose = Pose2D(0.0, 0.0, 0.0)
        self._cov: FloatArray = np.zeros((3, 3))

    @property
    def pose(self) -> Pose2D:
        """The last accepted T_world_robot (at the last scan)."""
        return self._pose

    @property
    def last_odometry(self) -> Pose2D | None:
        """The inner pose the last ``step`` saw (to extrapolate between scans)."""
        return self._last_odom

    def predict(self, odometry_pose: Pose2D) -> tuple[Pose2D, FloatArray]:
        """Prior for a scan at ``odometry_pose``: last pose plus the odometry increment."""
        if self._last_odom is None:
            return odometry_pose, np.diag([1e-6, 1e-6, 1e-8])
        delta = odometry_pose.relative_to(self._last_odom)
        prior = self._pose.compose(delta)
        cov = rotate_covariance(motion_covariance(self.config, delta), self._pose.theta_rad)
        return prior, cov

    def step(self, stamp_ns: int, odometry_pose: Pose2D, points: FloatArray) -> TrackStep:
        """Track one scan; ``points`` are robot-frame hits, shape (N, 2), metres."""
        cfg = self.config
        first = self._last_odom is None
        prior, prior_cov = self.predict(odometry_pose)
        if first:
            # The world frame is the odometry frame at the first scan.
            self._pose = odometry_pose
        result = self.matcher.match(points, prior, prior_cov)
        self._pose = result.pose
        self._cov = result.covariance
        self._last_odom = odometry_pose
        if first or not result.matched or result.overlap >= cfg.insert_min_fraction:
            if not result.matched and self.matcher.scans_inserted > 0:
                pass  # too few points: nothing worth inserting either way
            else:
                self.matcher.insert(result.pose, points)
        return TrackStep(stamp_ns, result.pose, result.covariance, result)
