"""The Mapper: a pose source plus an occupancy grid, driven by sensor samples.

It is the single object the server runtime, ``replay`` and ``sim-eval`` all drive:

    mapper = Mapper(config)
    mapper.on_encoders(sample)      # as encoder counts arrive
    mapper.on_compass(sample)       # as compass readings arrive
    update = mapper.on_scan(beams)  # per preprocessed scan: pose at its stamp + changed tiles

The Mapper does no I/O and keeps no per-scan history unless asked to
(``keep_trajectory=True``), so live use runs in constant memory.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from mapping import compose
from mapping.config import RobotConfig
from mapping.frames import sensor_pose
from mapping.fusion import Attitude, CompassFilter
from mapping.grid import ChangeSet, OccupancyGrid
from mapping.pose import Covariance, PoseSource, make_pose_source
from mapping.submap_anchor import Anchoring
from mapping.submaps import Anchor, SubmapConfig, SubmapStore
from mapping.types import Beams, CompassSample, EncoderSample, OdometryPoseSample, Pose2D


@dataclass(frozen=True, slots=True)
class MapUpdate:
    """Result of one scan: T_world_robot at the scan stamp, the grid changes, the covariance."""

    stamp_ns: int
    pose: Pose2D
    change: ChangeSet
    covariance: Covariance | None


class Mapper:
    """Grid map building from odometry, compass and laser (seed paper section 3).

    Args:
        config: the robot configuration.
        grid: a map to continue on (a partially known environment); a fresh
            ``OccupancyGrid(config.grid)`` when None.
        pose_source: overrides the source built from ``config.pose_source``.
        keep_trajectory: record ``(stamp_ns, pose)`` per scan in :attr:`trajectory`.
        submaps: the submap policy (``mapping.submaps``); submaps are kept only when the
            pose source has a pose graph (``scanmatch``), so ``odometry`` and ``fused``
            map into the single grid exactly as before.

    Submaps and re-composition: every scan also goes into the active submap (in the same
    ray walk as the live grid, ``mapping.submaps``); when the
    pose graph is optimised, :attr:`recompose_due` turns True and :meth:`recompose` (or
    :meth:`begin_recompose` / ``compose.run`` / :meth:`finish_recompose`, to compose on a
    worker thread) rebuilds the moved part of :attr:`grid` from the submaps.
    """

    def __init__(
        self,
        config: RobotConfig,
        grid: OccupancyGrid | None = None,
        *,
        pose_source: PoseSource | None = None,
        keep_trajectory: bool = False,
        submaps: SubmapConfig | None = None,
    ) -> None:
        self.config = config
        self.grid = grid if grid is not None else OccupancyGrid(config.grid)
        self.pose_source = pose_source if pose_source is not None else make_pose_source(config)
        # The attitude for the safety layer comes from its own filter, so it is available
        # whatever the pose source does with the compass.
        self._compass = CompassFilter(config.fusion)
        self.trajectory: list[tuple[int, Pose2D]] | None = [] if keep_trajectory else None
        self.scans = 0
        self.submaps = SubmapStore(self.grid.config, submaps)
        self._anchoring = Anchoring(self.submaps.config)
        # Anchors decided at estimate time, waiting for their integrate (same order).
        self._anchors: deque[tuple[int, Anchor | None]] = deque()
        self._base_pending = grid is not None
        # Scans integrated while a composition runs (laser pose, beams), for finish_recompose.
        self._journal: list[tuple[Pose2D, Beams]] | None = None
        self._job_store: SubmapStore | None = None
        self._workspace = compose.Workspace()

    @property
    def pose(self) -> Pose2D:
        """The latest T_world_robot."""
        return self.pose_source.pose

    @property
    def attitude(self) -> Attitude | None:
        """Latest pitch/roll (unfiltered) and filtered yaw; None before any compass reading."""
        return self._compass.attitude

    def on_encoders(self, sample: EncoderSample) -> None:
        """Feed cumulative encoder counts (in time order)."""
        self.pose_source.on_encoders(sample)

    def on_odometry_pose(self, sample: OdometryPoseSample) -> None:
        """Feed an integrated odometry pose (in time order)."""
        self.pose_source.on_odometry_pose(sample)

    def on_compass(self, sample: CompassSample) -> None:
        """Feed a compass reading (in time order)."""
        self._compass.update(sample)
        self.pose_source.on_compass(sample)

    def on_scan(self, beams: Beams) -> MapUpdate:
        """Estimate the pose at the scan's stamp and integrate the scan into the grid.

        Returns:
            the pose, the grid's ``ChangeSet`` (changed tiles, new version) and the pose
            covariance when the source gives one.
        """
        pose, covariance = self.estimate(beams)
        return self.integrate(beams, pose, covariance)

    def estimate(self, beams: Beams) -> tuple[Pose2D, Covariance | None]:
        """First half of :meth:`on_scan`: the pose (and covariance) at the scan's stamp.

        It touches only the pose source, never the grid, so a caller may run it on a worker
        thread (scan matching can take tens of milliseconds) provided every pose-source input
        (``on_encoders``, ``on_compass``, ``estimate``) goes through that same thread in order.
        Follow it with :meth:`integrate` for the same beams.
        """
        pose, covariance = self.pose_source.on_scan(beams, self.grid, self.config.laser_mount)
        self._anchors.append((beams.stamp_ns, self._anchoring.observe(self.pose_source)))
        return pose, covariance

    def integrate(self, beams: Beams, pose: Pose2D, covariance: Covariance | None = None) -> MapUpdate:
        """Second half of :meth:`on_scan`: integrate the beams seen from ``pose`` into the grid."""
        anchor = None
        while self._anchors:
            stamp, candidate = self._anchors.popleft()
            if stamp == beams.stamp_ns:
                anchor = candidate
                break
            if candidate is not None and candidate.node_poses is not None:
                # A scan estimated but never integrated (refused): keep its graph news.
                self.submaps.update_poses(candidate.generation, candidate.node_poses)
        laser = sensor_pose(pose, self.config.laser_mount)
        if anchor is not None and self._base_pending:
            # The map this mapper continues on, before this scan, is the fixed base layer.
            self._base_pending = False
            self.submaps.set_base(self.grid)
        if anchor is None:
            change = self.grid.integrate(laser, beams)
        else:
            change = self._to_submaps(laser, beams, anchor)
        self.scans += 1
        if self.trajectory is not None:
            self.trajectory.append((beams.stamp_ns, pose))
        return MapUpdate(beams.stamp_ns, pose, change, covariance)

    def _to_submaps(self, laser: Pose2D, beams: Beams, anchor: Anchor) -> ChangeSet:
        """The scan into the live grid and the active submap (one ray walk for both while
        the submap's anchor has not moved)."""
        if anchor.node_poses is not None:
            self.submaps.update_poses(anchor.generation, anchor.node_poses)
        change = self.submaps.integrate(laser, beams, anchor, live=self.grid)
        assert change is not None
        if self._journal is not None:
            self._journal.append((laser, beams))
        return change

    def replace_grid(self, grid: OccupancyGrid) -> None:
        """Continue on another map (an upload): it becomes the base layer of new submaps."""
        self.grid = grid
        self.submaps = SubmapStore(grid.config, self.submaps.config)
        self._base_pending = True
        self._journal = None
        # The graph (restored or live) belongs to the old map: the next one is new.
        self._anchoring.reset()
        forget = getattr(self.pose_source, "forget_restored_graph", None)
        if forget is not None:
            forget()

    def restore_submaps(self, store: SubmapStore, generation: int, slam: object | None) -> None:
        """Continue the submaps of a save (``mapping.slam_file``) on the map saved with them
        (:attr:`grid`), instead of making that map the base layer. ``slam``: the restored graph
        (its ``generation`` submaps hang on its nodes; the pose source holds it), or None."""
        self.submaps = store
        self._base_pending = False
        if slam is not None:
            self._anchoring.adopt(slam, generation)
        else:
            self._anchoring.adopt(object(), generation)  # later graphs are new generations

    @property
    def graph_owner(self) -> object | None:
        """The pose source's graph owner whose nodes the current submaps hang on, or None."""
        slam = getattr(self.pose_source, "slam", None)
        return slam if slam is not None and slam is self._anchoring.slam else None

    @property
    def submap_generation(self) -> int:
        """The generation of the submaps of :attr:`graph_owner`."""
        return self._anchoring.generation

    @property
    def recompose_due(self) -> bool:
        """True when the pose graph was optimised since the last composition was prepared."""
        return self.submaps.dirty

    def begin_recompose(self, force: bool = False) -> compose.ComposeJob | None:
        """Plan a re-composition (``compose.prepare``) and start recording the scans
        integrated until :meth:`finish_recompose`; None when nothing moved."""
        job = compose.prepare(self.submaps, self.grid, force, self._workspace)
        self._journal = [] if job is not None else None
        self._job_store = self.submaps if job is not None else None
        return job

    def finish_recompose(self, result: compose.ComposeResult) -> set[tuple[int, int]] | None:
        """Swap a composed region in (``compose.apply``); returns the changed tiles, or
        None when the grid changed geometry meanwhile (the moved submaps stay due)."""
        since = self._journal or []
        self._journal = None
        if self._job_store is not self.submaps:  # the map was replaced meanwhile
            return None
        self._job_store = None
        tiles = compose.apply(result, self.grid, since)
        if tiles is None:
            for sub, old in result.job.moved:
                sub.composed_pose = old
            self.submaps.dirty = True
        return tiles

    def recompose(self, force: bool = False) -> set[tuple[int, int]]:
        """Re-compose now, on this thread; returns the changed tiles."""
        job = self.begin_recompose(force)
        if job is None:
            return set()
        return self.finish_recompose(compose.run(job, self.grid)) or set()
