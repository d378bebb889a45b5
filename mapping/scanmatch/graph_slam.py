"""Keyframes, loop closures and pose-graph optimisation around the scan matcher.

Each scan is matched against a local likelihood field built from the last few keyframes
(so consecutive poses are consistent with each other). A scan becomes a keyframe when the
robot has moved or turned enough since the last one; keyframes are the pose-graph nodes,
joined by the tracked relative motion. Each new keyframe is also searched for, by
branch-and-bound over a wide window and every heading (``loop_closure``), in a submap
around the nearest old keyframe; a match that is unique, well constrained, within the
drift gate and confirmed by the reverse match adds a robust (Cauchy) loop-closure edge,
and the graph is re-optimised. Every scan remembers its pose
relative to its keyframe, so ``optimized_trajectory()`` returns all scans on the
optimised graph.
"""

from __future__ import annotations

import math

import numpy as np

from mapping.scanmatch.config import ScanMatchConfig
from mapping.scanmatch.field import LikelihoodField
from mapping.scanmatch.keyframe_merge import covering_keyframe, same_view
from mapping.scanmatch.loop_closure import search_loop
from mapping.scanmatch.matcher import MatchResult, ScanMatcher
from mapping.scanmatch.motion import motion_covariance, rotate_covariance
from mapping.scanmatch.posegraph import Edge, PoseGraph
from mapping.scanmatch.scan_trajectory import ScanTrajectory
from mapping.scanmatch.slam_parts import (
    SlamStats,
    SlamStep,
    motion_disagrees,
    subsample,
    to_world,
    voxel_filter,
)

__all__ = ["GraphSlam", "SlamStats", "SlamStep", "subsample", "voxel_filter"]
from mapping.types import BoolArray, FloatArray, Pose2D, wrap_angle


class GraphSlam:
    """Scan-to-local-map tracking plus a loop-closing pose graph (see module docstring).

    Args:
        config: matcher and graph settings.
        keep_trajectory: keep every scan's pose relative to its keyframe (replay writes
            them all); False keeps the keyframes only, so memory is bounded by the
            keyframe store (the live server).
    """

    def __init__(self, config: ScanMatchConfig, keep_trajectory: bool = True) -> None:
        self.config = config
        self.graph = PoseGraph(cauchy_scale=config.loop_cauchy_scale)
        self._local = ScanMatcher(config)
        self._kf_points: list[FloatArray] = []
        # Each keyframe's longest hit (m), in the first len(graph) entries (capacity doubles:
        # the footprint test reads it for every scan).
        self._kf_radius: FloatArray = np.zeros(0)
        # Path length (m) driven up to each keyframe, and at the last accepted closure.
        self._kf_path_m: list[float] = []
        self._path_at_close_m = 0.0
        # Per scan: (stamp_ns, keyframe index, pose relative to that keyframe).
        self._scans = ScanTrajectory(keep_trajectory)
        self._kf_stamp_ns: list[int] = []
        self._pose = Pose2D(0.0, 0.0, 0.0)
        self._cov: FloatArray = np.zeros((3, 3))
        self._last_odom: Pose2D | None = None
        self._last_stamp_ns = 0
        self._odom_frozen = False
        # (interval ns, matched motion) of the last scan: the constant-velocity prior.
        self._last_motion: tuple[int, Pose2D] | None = None
        self._since_kf_cov: FloatArray = np.zeros((3, 3))
        self._last_loop_try = -(10**9)
        self._last_try_closed = False
        self._local_first = 0
        # Keyframes in the local map (indices), and the keyframe the tracking is relative
        # to: the last one added, or an old one when revisiting a known area.
        self._local_ids: list[int] = []
        self._anchor = 0
        self._revisiting = False
        self._last_close_kf = -(10**9)
        self.keyframes_merged = 0
        self.loops_closed = 0
        self.loops_tried = 0
        # Refused loop searches, by the check that refused them.
        self.loop_refusals: dict[str, int] = {}

    @property
    def pose(self) -> Pose2D:
        """T_world_robot at the last scan (on the current graph)."""
        return self._pose

    @property
    def last_odometry(self) -> Pose2D | None:
        return self._last_odom

    def optimized_trajectory(self) -> list[tuple[int, Pose2D]]:
        """Every scan's (stamp_ns, T_world_robot) on the current, optimised graph; without
        ``keep_trajectory``, every keyframe's."""
        if not self._scans.keep:
            return [(t, self.graph.pose(k)) for k, t in enumerate(self._kf_stamp_ns)]
        return self._scans.world_poses(self.graph.poses_array())

    def keyframe_stamp_ns(self, k: int) -> int:
        """The stamp of the scan that became keyframe ``k``."""
        return self._kf_stamp_ns[k]

    def stats(self) -> SlamStats:
        """How big the keyframe store, the graph and the per-scan trajectory are."""
        edges = self.graph.edges
        return SlamStats(
            keyframes=len(self._kf_points),
            graph_edges=len(edges),
            loop_edges=sum(1 for e in edges if e.robust),
            trajectory_scans=len(self._scans),
            keyframes_merged=self.keyframes_merged,
            loops_closed=self.loops_closed,
        )

    # -- tracking -----------------------------------------------------------------------

    def step(self, stamp_ns: int, odometry_pose: Pose2D, points: FloatArray) -> SlamStep:
        """Process one scan; ``points`` are robot-frame hits, shape (N, 2), metres."""
        cfg = self.config
        points = voxel_filter(np.asarray(points, dtype=np.float64).reshape(-1, 2), cfg.voxel_m)
        if self._last_odom is None:
            self._pose = odometry_pose
            self._last_odom = odometry_pose
            self._last_stamp_ns = stamp_ns
            self._add_keyframe(stamp_ns, odometry_pose, points)
            return SlamStep(stamp_ns, odometry_pose, np.diag([1e-6, 1e-6, 1e-8]), False, True, False)
        delta = odometry_pose.relative_to(self._last_odom)
        result = self._match_from(points, delta)
        frozen = math.hypot(delta.x_m, delta.y_m) < 1e-6 and abs(delta.theta_rad) < 1e-6
        velocity = self._velocity_delta(stamp_ns)
        if (frozen or self._odom_frozen) and velocity is not None and motion_disagrees(delta, velocity, cfg):
            # The odometry's increment disagrees with the motion the scans just showed:
            # a stale odometry stream catching up in one jump (it froze while the robot
            # turned, and the scans already tracked that turn), or a wheel slip. Match
            # again from the constant-velocity prior and keep the better fit.
            other = self._match_from(points, velocity)
            if other.matched and other.mean_score > result.mean_score + cfg.second_prior_margin:
                result = other
        self._last_odom = odometry_pose
        self._odom_frozen = frozen
        self._last_motion = (stamp_ns - self._last_stamp_ns, result.pose.relative_to(self._pose))
        self._last_stamp_ns = stamp_ns
        self._pose = result.pose
        self._cov = result.covariance
        last_kf = self._anchor
        kf_pose = self.graph.pose(last_kf)
        rel = result.pose.relative_to(kf_pose)
        # The local map is anchored on the keyframes, so the match covariance is already
        # the uncertainty of the motion since the last keyframe.
        self._since_kf_cov = rotate_covariance(result.covariance, -kf_pose.theta_rad)
        is_kf = (
            math.hypot(rel.x_m, rel.y_m) >= cfg.keyframe_distance_m
            or abs(rel.theta_rad) >= cfg.keyframe_angle_rad
        ) and points.shape[0] >= cfg.min_points
        closed = False
        old = self._redundant_keyframe(result.pose, points) if is_kf else None
        if old is not None:
            # A known place: track relative to an old keyframe instead of adding one, so
            # the keyframe store stays flat while the robot stays in mapped space.
            if old != self._anchor:
                self._anchor = old
                self._revisiting = True
                self._since_kf_cov = np.zeros((3, 3))
                self._rebuild_local()
            self.keyframes_merged += 1
            self._scans.append(stamp_ns, old, result.pose.relative_to(self.graph.pose(old)))
            is_kf = False
        elif is_kf:
            closed = self._add_keyframe(stamp_ns, result.pose, points)
        else:
            self._scans.append(stamp_ns, last_kf, rel)
        return SlamStep(stamp_ns, self._pose, self._cov, result.matched, is_kf, closed)

    def _match_from(self, points: FloatArray, delta: Pose2D) -> MatchResult:
        """Match ``points`` against the local map from the prior ``pose * delta``."""
        prior = self._pose.compose(delta)
        prior_cov = rotate_covariance(motion_covariance(self.config, delta), self._pose.theta_rad)
        usable = self._in_local_footprint(points, prior)
        match_points = points[usable] if int(usable.sum()) >= self.config.min_points else points
        return self._local.match(match_points, prior, prior_cov)

    def _velocity_delta(self, stamp_ns: int) -> Pose2D | None:
        """The last matched motion, scaled to this scan's interval (None before two scans)."""
        if self._last_motion is None:
            return None
        dt_last, motion = self._last_motion
        dt = stamp_ns - self._last_stamp_ns
        if dt_last <= 0 or dt <= 0:
            return None
        # Quarter steps of the interval ratio: a log's stamp jitter (ns rounding of the
        # same clock in two formats) must not change the prior.
        k = min(max(round(4.0 * dt / dt_last) / 4.0, 0.25), 2.0)
        return Pose2D(motion.x_m * k, motion.y_m * k, motion.theta_rad * k)

    def _in_local_footprint(self, points: FloatArray, prior: Pose2D) -> BoolArray:
        """Which points, placed at the prior, fall where the local map's keyframes could see.

        A hit beyond what the map has explored (the next stretch of a corridor wall) finds
        no wall in the map at the true pose but does at a pose shifted back, so scoring it
        pulls every match backwards: in a featureless corridor the estimate then crawls
        behind the truth. Those points are left out of the match (decided once, at the
        prior). A keyframe's footprint is a disc of its longest hit, less a margin.
        """
        cfg = self.config
        if not cfg.footprint_filter or points.shape[0] == 0:
            return np.ones(points.shape[0], dtype=bool)
        ids = np.asarray(self._local_ids, dtype=np.int64)
        kfs = self.graph.poses_array()[ids]
        radius = self._kf_radius[ids] - cfg.footprint_margin_m
        c, s = math.cos(prior.theta_rad), math.sin(prior.theta_rad)
        wx = prior.x_m + c * points[:, 0] - s * points[:, 1]
        wy = prior.y_m + s * points[:, 0] + c * points[:, 1]
        d2 = (wx[:, None] - kfs[None, :, 0]) ** 2 + (wy[:, None] - kfs[None, :, 1]) ** 2
        inside: BoolArray = np.any(d2 < np.maximum(radius, 0.0)[None, :] ** 2, axis=1)
        return inside

    def _add_keyframe(self, stamp_ns: int, pose: Pose2D, points: FloatArray) -> bool:
        """Add a graph node (and its edge from the previous one), try a loop closure,
        refresh the local map; True if a closure was added."""
        cfg = self.config
        k = self.graph.add_node(pose)
        self._kf_points.append(np.ascontiguousarray(points, dtype=np.float64))
        if k == self._kf_radius.shape[0]:
            self._kf_radius = np.resize(self._kf_radius, max(64, 2 * k))
        self._kf_radius[k] = float(np.hypot(points[:, 0], points[:, 1]).max()) if points.size else 0.0
        prev_id = self._anchor
        if k == 0:
            self._kf_path_m.append(0.0)
        else:
            step = pose.relative_to(self.graph.pose(prev_id))
            self._kf_path_m.append(self._kf_path_m[-1] + math.hypot(step.x_m, step.y_m))
        self._scans.append(stamp_ns, k, Pose2D(0.0, 0.0, 0.0))
        self._kf_stamp_ns.append(stamp_ns)
        if k > 0:
            prev = self.graph.pose(prev_id)
            cov = self._since_kf_cov + np.diag(
                [cfg.edge_min_sigma_m**2, cfg.edge_min_sigma_m**2, cfg.edge_min_sigma_rad**2]
            )
            info = np.asarray(np.linalg.inv(cov), dtype=np.float64)
            self.graph.add_edge(Edge(prev_id, k, pose.relative_to(prev), info))
        self._anchor = k
        self._revisiting = False
        self._since_kf_cov = np.zeros((3, 3))
        closed = False
        wait = cfg.loop_after_close_keyframes if self._last_try_closed else cfg.loop_every_keyframes
        if cfg.loop_closure and k - self._last_loop_try >= wait:
            closed = self._try_loop(k)
        if closed or len(self._local_ids) >= 2 * cfg.local_keyframes:
            self._rebuild_local()
        else:
            # Cheap path: add the new keyframe; the window is trimmed at the next rebuild
            # (a max-field cannot forget points), so it holds between N and 2N keyframes.
            self._local.insert(pose, self._kf_points[k])
            self._local_ids.append(k)
        return closed

    def _redundant_keyframe(self, pose: Pose2D, points: FloatArray) -> int | None:
        """A keyframe that already covers ``pose`` (``mapping.scanmatch.keyframe_merge``),
        or None (always with ``keyframe_merge`` off). Candidates for the same view: the
        local map's keyframes (tracked against, so consistent with the estimate), or every
        old one when the estimate is tied to the old map (a loop closure was accepted in
        the last few keyframes, or the tracking already runs on old keyframes); only then
        may a scan with nothing new in sight stay on its keyframe."""
        cfg = self.config
        n = len(self.graph)
        if not cfg.keyframe_merge or n == 0:
            return None
        tied = self._revisiting or n - 1 - self._last_close_kf <= cfg.loop_after_close_keyframes
        ids = set(self._local_ids)
        if tied:
            ids.update(range(max(0, n - cfg.local_keyframes)))
        ids.discard(self._anchor)
        all_poses = self.graph.poses_array()
        same = same_view(cfg, pose, ids, all_poses)
        if same is not None or not tied:
            return same
        world = to_world(pose, points)
        field = self._local.field
        return covering_keyframe(cfg, pose, world, field, self._anchor, self._local_ids, all_poses)

    def _rebuild_local(self) -> None:
        """Local map = the last ``local_keyframes`` keyframes at their graph poses; when
        revisiting (tracking on an old keyframe), the ``local_keyframes`` nearest to it."""
        cfg = self.config
        k = len(self.graph) - 1
        centre = self.graph.pose(self._anchor)
        if self._revisiting:
            poses = self.graph.poses_array()
            dist = np.hypot(poses[:, 0] - centre.x_m, poses[:, 1] - centre.y_m)
            ids = sorted(int(i) for i in np.argsort(dist, kind="stable")[: cfg.local_keyframes])
        else:
            self._local_first = max(0, k - cfg.local_keyframes + 1)
            ids = list(range(self._local_first, k + 1))
        local = ScanMatcher(cfg)
        local.field = LikelihoodField(
            cfg.resolution_m, cfg.sigma_m, size_m=2.0 * cfg.max_range_m, centre=(centre.x_m, centre.y_m)
        )
        for i in ids:
            local.insert(self.graph.pose(i), self._kf_points[i])
        self._local = local
        self._local_ids = ids

    # -- loop closure -------------------------------------------------------------------

    def _reverse_agrees(self, cand: int, k: int, z: Pose2D) -> bool:
        """The independent check of a closure: match the old keyframe's scan the other way,
        into the current local map from its own graph pose (a different prior, a different
        map), and require the same relative pose. A match biased by the submap's partial
        view (it slides the scan towards where the submap has walls) is not repeated the
        other way round; a true one is."""
        cfg = self.config
        back = search_loop(
            cfg, self._local, subsample(self._kf_points[cand], cfg.loop_max_points), self.graph.pose(cand)
        )
        if back.match is None:
            return False
        z_back = self.graph.pose(k).relative_to(back.match.pose)
        return (
            math.hypot(z_back.x_m - z.x_m, z_back.y_m - z.y_m) <= cfg.loop_agree_m
            and abs(wrap_angle(z_back.theta_rad - z.theta_rad)) <= cfg.loop_agree_rad
        )

    def _try_loop(self, k: int) -> bool:
        cfg = self.config
        poses = self.graph.poses_array()
        old = poses[: max(0, k - cfg.loop_min_gap_keyframes)]
        if old.shape[0] == 0:
            return False
        here = poses[k]
        dist = np.hypot(old[:, 0] - here[0], old[:, 1] - here[1])
        cand = int(np.argmin(dist))
        if dist[cand] > cfg.loop_radius_m:
            return False
        self.loops_tried += 1
        self._last_loop_try = k
        self._last_try_closed = False
        sub = ScanMatcher(cfg)
        centre = self.graph.pose(cand)
        sub.field = LikelihoodField(
            cfg.resolution_m, cfg.sigma_m, size_m=2.0 * cfg.max_range_m, centre=(centre.x_m, centre.y_m)
        )
        lo = max(0, cand - cfg.loop_submap_keyframes)
        hi = min(old.shape[0], cand + cfg.loop_submap_keyframes + 1)
        for i in range(lo, hi):
            sub.insert(self.graph.pose(i), self._kf_points[i])
        guess = self.graph.pose(k)
        found = search_loop(cfg, sub, subsample(self._kf_points[k], cfg.loop_max_points), guess)
        result = found.match
        if result is None:
            self.loop_refusals[found.reason] = self.loop_refusals.get(found.reason, 0) + 1
            return False
        # Gate: the correction must be one the drift since the last closure can explain.
        # Periodic structure (a corridor's doors) gives confident matches one period off;
        # those need a correction far larger than a few metres of odometry drift.
        correction = math.hypot(result.pose.x_m - guess.x_m, result.pose.y_m - guess.y_m)
        driven = self._kf_path_m[k] - self._path_at_close_m
        if correction > cfg.loop_gate_min_m + cfg.loop_gate_per_m * driven:
            self.loop_refusals["gate"] = self.loop_refusals.get("gate", 0) + 1
            return False
        # The submap is rigid in the world frame of node ``cand``: the closure is the
        # matched pose of k seen from cand's current estimate.
        z = result.pose.relative_to(centre)
        if cfg.loop_reverse_check and not self._reverse_agrees(cand, k, z):
            self.loop_refusals["reverse"] = self.loop_refusals.get("reverse", 0) + 1
            return False
        floor = np.diag([cfg.loop_min_sigma_m**2] * 2 + [cfg.loop_min_sigma_rad**2])
        info = np.asarray(np.linalg.inv(result.covariance + floor), dtype=np.float64)
        self.graph.add_edge(Edge(cand, k, z, info, robust=True))
        self.graph.optimize(iterations=cfg.graph_iterations)
        self.loops_closed += 1
        self._last_close_kf = k
        self._path_at_close_m = self._kf_path_m[k]
        self._last_try_closed = True
        self._pose = self.graph.pose(k)
        return True
