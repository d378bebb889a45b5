"""Small pieces of :class:`mapping.scanmatch.graph_slam.GraphSlam`: what one step returns,
the sizes it reports, and the point filters and geometry it applies to every scan."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mapping.scanmatch.config import ScanMatchConfig
from mapping.types import FloatArray, Pose2D, wrap_angle


@dataclass(frozen=True, slots=True)
class SlamStep:
    """One processed scan: T_world_robot, its 3x3 covariance, and what happened."""

    stamp_ns: int
    pose: Pose2D
    covariance: FloatArray
    matched: bool
    keyframe: bool
    loop_closed: bool


@dataclass(frozen=True, slots=True)
class SlamStats:
    """Sizes of the SLAM state (for long-run memory checks; read from any thread)."""

    keyframes: int
    graph_edges: int
    loop_edges: int
    trajectory_scans: int
    keyframes_merged: int
    loops_closed: int


def to_world(pose: Pose2D, points: FloatArray) -> tuple[FloatArray, FloatArray]:
    c, s = math.cos(pose.theta_rad), math.sin(pose.theta_rad)
    return (
        pose.x_m + c * points[:, 0] - s * points[:, 1],
        pose.y_m + s * points[:, 0] + c * points[:, 1],
    )


def voxel_filter(points: FloatArray, voxel_m: float) -> FloatArray:
    """Keep the first point in each ``voxel_m`` square (scan order), so dense close-range
    beams do not outvote sparse far ones and matching cost stays bounded."""
    if voxel_m <= 0.0 or points.shape[0] == 0:
        return points
    keys = np.floor(points / voxel_m).astype(np.int64)
    _, first = np.unique(keys[:, 0] * 1_000_003 + keys[:, 1], return_index=True)
    out: FloatArray = points[np.sort(first)]
    return out


def motion_disagrees(a: Pose2D, b: Pose2D, cfg: ScanMatchConfig) -> bool:
    """True when two motion increments differ by more than half the local search window."""
    return (
        abs(wrap_angle(a.theta_rad - b.theta_rad)) > 0.5 * cfg.search_theta_rad
        or math.hypot(a.x_m - b.x_m, a.y_m - b.y_m) > 0.5 * cfg.search_xy_m
    )


def subsample(points: FloatArray, max_points: int) -> FloatArray:
    """Every k-th point so that at most ``max_points`` remain."""
    if points.shape[0] <= max_points:
        return points
    step = -(-points.shape[0] // max_points)
    out: FloatArray = points[::step]
    return out
