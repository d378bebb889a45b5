"""Which old keyframe already covers a scan that would become a keyframe.

Two tests keep the keyframe store bounded by the area covered, not by the time spent in
it (``GraphSlam`` tracks the scan against the keyframe returned instead of adding one):

* :func:`same_view`: a candidate closer than ``keyframe_merge_fraction`` of the keyframe
  spacing in position and in heading (driving back and forth, laps of a known loop).
* :func:`covering_keyframe`: while tracking on old keyframes, the keyframe tracked against
  when the scan is near it, whatever its heading, and the local map already holds what the
  scan sees (turns in place in a known room, which :func:`same_view` misses: every turn
  ends at a new heading).
"""

from __future__ import annotations

import math

import numpy as np

from mapping.scanmatch.config import ScanMatchConfig
from mapping.scanmatch.field import LikelihoodField
from mapping.types import FloatArray, Pose2D

#: Field value above which a hit counts as on a mapped wall: within about 1.5 sigma of one.
COVERED_VALUE = 0.3


def _turn(poses: FloatArray, pose: Pose2D) -> FloatArray:
    out: FloatArray = np.abs((poses[:, 2] - pose.theta_rad + math.pi) % (2.0 * math.pi) - math.pi)
    return out


def same_view(cfg: ScanMatchConfig, pose: Pose2D, ids: set[int], all_poses: FloatArray) -> int | None:
    """The nearest keyframe of ``ids`` within the merge fraction in position and heading."""
    if not ids:
        return None
    cand = np.fromiter(sorted(ids), dtype=np.int64)
    poses = all_poses[cand]
    dist = np.hypot(poses[:, 0] - pose.x_m, poses[:, 1] - pose.y_m)
    near = (dist < cfg.keyframe_merge_fraction * cfg.keyframe_distance_m) & (
        _turn(poses, pose) < cfg.keyframe_merge_fraction * cfg.keyframe_angle_rad
    )
    if not near.any():
        return None
    return int(cand[np.flatnonzero(near)[np.argmin(dist[near])]])


def covering_keyframe(
    cfg: ScanMatchConfig,
    pose: Pose2D,
    world_points: tuple[FloatArray, FloatArray],
    field: LikelihoodField | None,
    anchor: int,
    local_ids: list[int],
    all_poses: FloatArray,
) -> int | None:
    """``anchor`` (the keyframe tracked against; or, within ``keyframe_cover_switch_rad``
    of the heading, another of ``local_ids`` at least ``keyframe_cover_min_age`` keyframes
    old) when ``pose`` is within ``keyframe_cover_radius_m`` of it, whatever the heading,
    and at least ``keyframe_cover_fraction`` of the scan's hits (``world_points``, at
    ``pose``) lie on walls the local map's ``field`` holds. None otherwise.

    Measured (Intel, whole log): staying on the tracked keyframe keeps 0.0230 m / 0.354 deg;
    also switching to local keyframes at any heading gave 1.21 m (the long relations broke:
    2.9 m at >= 60 s), so switching is off by default.
    """
    if cfg.keyframe_cover_fraction <= 0.0 or field is None or world_points[0].size == 0:
        return None
    newest_old = all_poses.shape[0] - 1 - cfg.keyframe_cover_min_age
    cand = np.fromiter(sorted({i for i in local_ids if i <= newest_old} | {anchor}), dtype=np.int64)
    poses = all_poses[cand]
    near = np.hypot(poses[:, 0] - pose.x_m, poses[:, 1] - pose.y_m) < cfg.keyframe_cover_radius_m
    if not near.any():
        return None
    if field.covered_fraction(*world_points, COVERED_VALUE) < cfg.keyframe_cover_fraction:
        return None
    if near[np.searchsorted(cand, anchor)]:
        return anchor
    turn = _turn(poses, pose)
    turn[~near] = np.inf
    best = int(np.argmin(turn))
    return int(cand[best]) if turn[best] <= cfg.keyframe_cover_switch_rad else None
