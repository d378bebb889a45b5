"""The ``scanmatch`` pose source: an inner odometry(+compass) source corrected by scans.

The inner source gives the prior (its motion between scans) and the fallback (scans with
too few hits keep the prior). Between scans, :attr:`pose` is the last corrected pose
plus the inner source's motion since that scan, so the live pose never jumps back.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import numpy as np

from mapping.frames import beams_to_laser_points, laser_to_robot
from mapping.scanmatch.config import ScanMatchConfig
from mapping.scanmatch.graph_slam import GraphSlam, SlamStats
from mapping.scanmatch.graph_store import resume
from mapping.types import Beams, CompassSample, EncoderSample, FloatArray, OdometryPoseSample, Pose2D

if TYPE_CHECKING:
    from mapping.frames import LaserMount
    from mapping.grid import OccupancyGrid
    from mapping.pose import PoseSource


def beams_to_robot_points(beams: Beams, mount: LaserMount, config: ScanMatchConfig) -> FloatArray:
    """Hit beams within the matcher's range limits, as robot-frame points (N, 2)."""
    r = np.asarray(beams.ranges_m, dtype=np.float64)
    keep = np.asarray(beams.hit, dtype=bool) & (r >= config.min_range_m) & (r <= config.max_range_m)
    keep &= np.isfinite(r)
    laser = beams_to_laser_points(beams)[keep]
    return laser_to_robot(laser, mount)


class ScanMatchSource:
    """A :class:`mapping.pose.PoseSource` that scan-matches on top of ``inner``.

    Args:
        config: matcher settings.
        inner: the prior, e.g. the fused odometry + compass source. It receives every
            proprioceptive sample and every scan first.
        keep_trajectory: keep every scan for :meth:`optimized_trajectory` (replay);
            False keeps keyframes only and forgets earlier sessions (the live server, so
            memory stays bounded in long runs).
    """

    def __init__(self, config: ScanMatchConfig, inner: PoseSource, keep_trajectory: bool = True) -> None:
        self.config = config
        self.inner = inner
        self.keep_trajectory = keep_trajectory
        self.slam = GraphSlam(config, keep_trajectory)
        # A graph restored from a save (``restore_graph``): the next ``set_pose`` resumes it.
        self._resume: GraphSlam | None = None
        # Trajectories of earlier sessions (before a ``set_pose`` re-anchor).
        self._finished: list[tuple[int, Pose2D]] = []
        self.last_covariance: FloatArray | None = None

    def on_encoders(self, sample: EncoderSample) -> None:
        self.inner.on_encoders(sample)

    def on_odometry_pose(self, sample: OdometryPoseSample) -> None:
        self.inner.on_odometry_pose(sample)

    def on_compass(self, sample: CompassSample) -> None:
        self.inner.on_compass(sample)

    def on_scan(
        self, beams: Beams, grid: OccupancyGrid, mount: LaserMount
    ) -> tuple[Pose2D, FloatArray | None]:
        """Match the scan; returns T_world_robot and its 3x3 covariance.

        ``grid`` (the output map) is only passed on to ``inner``: the matcher keeps its
        own likelihood fields at its working resolution.
        """
        inner_pose, _ = self.inner.on_scan(beams, grid, mount)
        points = beams_to_robot_points(beams, mount, self.config)
        # The first scan of a session (also after ``set_pose``) takes the inner pose as is.
        step = self.slam.step(beams.stamp_ns, inner_pose, points)
        self.last_covariance = step.covariance
        return step.pose, step.covariance

    @property
    def pose(self) -> Pose2D:
        """The last corrected pose plus the inner source's motion since that scan."""
        last = self.slam.last_odometry
        if last is None:
            return self.inner.pose
        return self.slam.pose.compose(self.inner.pose.relative_to(last))

    def set_pose(self, pose: Pose2D) -> None:
        """Re-anchor: start a new map and graph at ``pose`` (the old one is kept for
        :meth:`optimized_trajectory`); or, the first time after :meth:`restore_graph`,
        continue the restored graph from ``pose`` (``graph_store.resume``)."""
        resumed, self._resume = self._resume, None
        if resumed is not None and resumed is self.slam:
            resume(resumed, pose)
        else:
            if self.keep_trajectory:
                self._finished.extend(self.slam.optimized_trajectory())
            self.slam = GraphSlam(self.config, self.keep_trajectory)
        self.inner.set_pose(pose)

    def restore_graph(self, slam: GraphSlam) -> None:
        """Take a graph restored from a save (``graph_store.restore``): it is the graph
        (and is saved again) from now, and the next :meth:`set_pose` (the localization on
        the saved map) continues it instead of starting a new one."""
        self.slam = slam
        self._resume = slam

    def forget_restored_graph(self) -> None:
        """The map the restored graph belongs to was replaced: the next :meth:`set_pose`
        starts a new graph."""
        self._resume = None

    def stats(self) -> SlamStats:
        """Sizes of the current graph (``trajectory_scans`` includes earlier sessions)."""
        st = self.slam.stats()
        return dataclasses.replace(st, trajectory_scans=st.trajectory_scans + len(self._finished))

    def optimized_trajectory(self) -> list[tuple[int, Pose2D]]:
        """Every scan's (stamp_ns, T_world_robot) after pose-graph optimisation (without
        ``keep_trajectory``: the current graph's keyframes).

        Replay should write this instead of the live per-scan poses: loop closures move
        past poses, and the live poses cannot be changed after they were emitted.
        """
        return self._finished + self.slam.optimized_trajectory()
