"""The odometry prior's noise model: how uncertain an odometry increment is."""

from __future__ import annotations

import math

import numpy as np

from mapping.scanmatch.config import ScanMatchConfig
from mapping.types import FloatArray, Pose2D


def motion_covariance(cfg: ScanMatchConfig, delta: Pose2D) -> FloatArray:
    """Covariance over (x_m, y_m, theta_rad), in the frame of the earlier pose, of an
    odometry increment ``delta``: a floor plus terms growing with distance and turn."""
    dist = math.hypot(delta.x_m, delta.y_m)
    s_xy = cfg.odom_xy_min_m + cfg.odom_xy_per_m * dist
    s_th = (
        cfg.odom_theta_min_rad + cfg.odom_theta_per_rad * abs(delta.theta_rad) + cfg.odom_theta_per_m * dist
    )
    return np.diag([s_xy * s_xy, s_xy * s_xy, s_th * s_th])


def rotate_covariance(cov: FloatArray, theta_rad: float) -> FloatArray:
    """Express an (x, y, theta) covariance in a frame rotated by ``theta_rad``."""
    c, s = math.cos(theta_rad), math.sin(theta_rad)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    out: FloatArray = rot @ cov @ rot.T
    return out
