"""Scan matcher settings: one frozen dataclass, built from the config's ``scanmatch`` dict.

The table is validated by ``mapping.config_schema`` (pydantic, the project's one settings
mechanism); :meth:`ScanMatchConfig.__post_init__` adds the ranges.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

from mapping.config_schema import build


class ScanMatchConfigError(ValueError):
    """A ``scanmatch`` setting is unknown or out of range; the message names the key."""


@dataclass(frozen=True, slots=True)
class ScanMatchConfig:
    """Tuning of the scan matcher: one default set for every log and robot (no per-log
    values). Measured on Freiburg Intel, FR079 and MIT CSAIL (``server/bench/scanmatch.py``).

    Field and search (per scan, against the local map):
        resolution_m: likelihood-field cell size.
        sigma_m: hit profile standard deviation in the field.
        search_xy_m: half-width of the translational search window around the prior.
        search_theta_rad: half-width of the heading window.
        coarse_step_cells / coarse_theta_step_rad: the coarse pass strides.
        fine_theta_step_rad: the fine pass heading step.
        gn_iterations: Gauss-Newton refinement iterations.
        second_prior_margin: when the odometry increment and the constant-velocity one
            disagree by more than half the window, both are matched; the velocity one wins
            if its mean field score is higher by more than this.
    Points:
        min_range_m / max_range_m: hits outside are not used for matching.
        min_points: fewer usable hits than this: no match, the prior is returned.
        voxel_m: keep one hit per square of this size (0 = all).
        footprint_filter / footprint_margin_m: match only hits that land (at the prior)
            inside the local keyframes' sensor discs shrunk by the margin.
    Noise model:
        point_sigma: residual scale of one point in field units (1 - M).
        effective_points: the scan counts as at most this many independent points
            (neighbouring beams are correlated; without this the match is overconfident).
        odom_xy_per_m, odom_xy_min_m: prior translation sigma = min + per_m * distance.
        odom_theta_per_rad, odom_theta_per_m, odom_theta_min_rad: prior heading sigma.
    Keyframes and local map:
        keyframe_distance_m / keyframe_angle_rad: motion that makes a scan a keyframe.
        local_keyframes: the local map holds the last N to 2N keyframes.
        keyframe_merge: once a loop closure ties the estimate to the old map, a scan that
            would become a keyframe where an old keyframe already stands (within
            ``keyframe_merge_fraction`` of the keyframe spacing, in position and heading)
            is tracked relative to that old keyframe instead: the keyframe store and the
            graph are bounded by the area covered, not by the time spent in it.
        keyframe_cover_radius_m / keyframe_cover_fraction: while tracking on old keyframes
            (revisiting, or a closure in the last few keyframes), a scan within
            ``keyframe_cover_radius_m`` of the keyframe it is tracked against, whatever its
            heading, whose hits lie on walls the local map already holds (at least
            ``keyframe_cover_fraction`` of them) adds no keyframe: turning in place where
            the map is known covers nothing new (0 fraction: off).
        keyframe_cover_min_age / keyframe_cover_switch_rad: the same test may instead move
            the tracking to another local-map keyframe at least ``min_age`` keyframes old
            within ``switch_rad`` of the scan's heading (default 0: never; 45 deg cost
            Intel's long relations, see the note in ``GraphSlam._covering_keyframe``).
        edge_min_sigma_m / edge_min_sigma_rad: floor of a keyframe-to-keyframe edge.
    Loop closure:
        loop_closure: search for closures at all.
        loop_every_keyframes / loop_after_close_keyframes: keyframes between attempts
            (after a failed / a successful one).
        loop_min_gap_keyframes: only keyframes at least this much older are candidates.
        loop_radius_m: the nearest candidate must be this close (current estimate).
        loop_submap_keyframes: the candidate's submap spans +-N keyframes.
        loop_search_xy_m / loop_search_theta_rad: the half-widths of the branch-and-bound
            window around the current estimate (``pi``: every heading).
        loop_search_resolution_m: cell size of that search (the submap's field max-pooled
            to it; the winner is then refined at ``resolution_m``).
        loop_max_points: scan points used in the wide search.
        loop_min_score: accept only if the mean field value under the points reaches this.
        loop_min_uniqueness / loop_basin_m / loop_basin_rad: ... and the best match in any
            other basin (farther than the basin size in x, y or heading) scores below
            ``1 - loop_min_uniqueness`` of the winner (rows of identical rooms do not).
        loop_max_sigma_m: ... and the match is this well constrained.
        loop_reverse_check / loop_agree_m / loop_agree_rad: ... and the old keyframe's
            scan, searched the same way in the current local map from its own graph pose,
            gives the same closure within these tolerances (an independent second match).
        loop_gate_min_m / loop_gate_per_m: ... and it moves the keyframe by at most
            min + per_m * (distance driven since the last accepted closure).
        loop_min_sigma_m / loop_min_sigma_rad: floor of a closure edge's uncertainty.
        loop_cauchy_scale: robust kernel scale (Mahalanobis) of closure edges.
        graph_iterations: Gauss-Newton iterations per optimisation.
    """

    resolution_m: float = 0.05
    sigma_m: float = 0.05
    search_xy_m: float = 0.3
    search_theta_rad: float = math.radians(10.0)
    coarse_step_cells: int = 2
    coarse_theta_step_rad: float = math.radians(1.0)
    fine_theta_step_rad: float = math.radians(0.25)
    gn_iterations: int = 10
    second_prior_margin: float = 0.0
    min_range_m: float = 0.1
    max_range_m: float = 30.0
    min_points: int = 20
    voxel_m: float = 0.05
    footprint_filter: bool = True
    footprint_margin_m: float = 0.3
    point_sigma: float = 0.3
    effective_points: float = 60.0
    odom_xy_per_m: float = 0.1
    odom_xy_min_m: float = 0.02
    odom_theta_per_rad: float = 0.1
    odom_theta_per_m: float = 0.05
    odom_theta_min_rad: float = math.radians(1.0)
    keyframe_distance_m: float = 0.3
    keyframe_angle_rad: float = math.radians(10.0)
    local_keyframes: int = 30
    keyframe_merge: bool = True
    keyframe_merge_fraction: float = 0.5
    keyframe_cover_radius_m: float = 0.3
    keyframe_cover_fraction: float = 0.9
    keyframe_cover_min_age: int = 3
    keyframe_cover_switch_rad: float = 0.0
    edge_min_sigma_m: float = 0.01
    edge_min_sigma_rad: float = math.radians(0.25)
    loop_closure: bool = True
    loop_every_keyframes: int = 3
    loop_after_close_keyframes: int = 5
    loop_max_points: int = 150
    loop_min_gap_keyframes: int = 40
    loop_radius_m: float = 4.0
    loop_submap_keyframes: int = 10
    loop_search_xy_m: float = 2.5
    loop_search_theta_rad: float = math.radians(45.0)
    loop_min_score: float = 0.55
    loop_search_resolution_m: float = 0.1
    loop_min_uniqueness: float = 0.1
    loop_basin_m: float = 1.0
    loop_basin_rad: float = math.radians(20.0)
    loop_reverse_check: bool = True
    loop_agree_m: float = 0.2
    loop_agree_rad: float = math.radians(2.0)
    loop_max_sigma_m: float = 0.05
    loop_gate_min_m: float = 0.3
    loop_gate_per_m: float = 0.05
    loop_min_sigma_m: float = 0.02
    loop_min_sigma_rad: float = math.radians(0.5)
    loop_cauchy_scale: float = 3.0
    graph_iterations: int = 6

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.type == "bool":
                if not isinstance(value, bool):
                    raise ScanMatchConfigError(f"scanmatch.{f.name}: expected true/false, got {value!r}")
                continue
            if not isinstance(value, int | float) or isinstance(value, bool) or not math.isfinite(value):
                raise ScanMatchConfigError(f"scanmatch.{f.name}: expected a finite number, got {value!r}")
            if f.type == "int" and not isinstance(value, int):
                raise ScanMatchConfigError(f"scanmatch.{f.name}: expected an integer, got {value!r}")
            if value < 0:
                raise ScanMatchConfigError(f"scanmatch.{f.name}: must not be negative, got {value!r}")
        for name in ("resolution_m", "sigma_m", "point_sigma", "effective_points"):
            if getattr(self, name) <= 0:
                raise ScanMatchConfigError(f"scanmatch.{name}: must be positive")
        if self.coarse_step_cells < 1 or self.coarse_theta_step_rad <= 0 or self.fine_theta_step_rad <= 0:
            raise ScanMatchConfigError("scanmatch: search steps must be positive")
        if self.max_range_m <= self.min_range_m:
            raise ScanMatchConfigError("scanmatch.max_range_m: must exceed min_range_m")
        # Bounds that keep one scan's work and memory finite (a typo must not hang the robot).
        if self.resolution_m < 0.01:
            raise ScanMatchConfigError("scanmatch.resolution_m: must be at least 0.01 m")
        if self.search_xy_m > 2.0 or self.loop_search_xy_m > 5.0:
            raise ScanMatchConfigError("scanmatch: search_xy_m <= 2 m and loop_search_xy_m <= 5 m")
        if self.search_theta_rad > math.pi / 2 or self.loop_search_theta_rad > math.pi:
            raise ScanMatchConfigError(
                "scanmatch: search_theta_rad must be at most pi/2 and loop_search_theta_rad at most pi"
            )
        if self.loop_basin_m <= 0.0 or self.loop_basin_rad <= 0.0:
            raise ScanMatchConfigError("scanmatch: loop_basin_m and loop_basin_rad must be positive")
        if self.loop_min_score > 1.0 or self.loop_min_uniqueness > 1.0:
            raise ScanMatchConfigError("scanmatch: loop_min_score and loop_min_uniqueness must be at most 1")
        if self.keyframe_merge_fraction > 1.0 or self.keyframe_cover_fraction > 1.0:
            raise ScanMatchConfigError(
                "scanmatch.keyframe_merge_fraction and keyframe_cover_fraction: must be at most 1"
            )


def scanmatch_config_from_dict(d: dict[str, Any] | None) -> ScanMatchConfig:
    """Build a ``ScanMatchConfig``; unknown keys are an error naming the key.

    An integer setting also takes a whole float (``local_keyframes = 20.0``), as it always has.
    """
    if d is None:
        return ScanMatchConfig()
    if isinstance(d, dict):
        ints = {f.name for f in fields(ScanMatchConfig) if f.type == "int"}
        d = {k: int(v) if k in ints and isinstance(v, float) and v.is_integer() else v for k, v in d.items()}
    return build(ScanMatchConfig, d, ScanMatchConfigError, prefix="scanmatch")
