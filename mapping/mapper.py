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

from dataclasses import dataclass

from mapping.config import RobotConfig
from mapping.frames import sensor_pose
from mapping.fusion import Attitude, CompassFilter
from mapping.grid import ChangeSet, OccupancyGrid
from mapping.pose import Covariance, PoseSource, make_pose_source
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
    """

    def __init__(
        self,
        config: RobotConfig,
        grid: OccupancyGrid | None = None,
        *,
        pose_source: PoseSource | None = None,
        keep_trajectory: bool = False,
    ) -> None:
        self.config = config
        self.grid = grid if grid is not None else OccupancyGrid(config.grid)
        self.pose_source = pose_source if pose_source is not None else make_pose_source(config)
        # The attitude for the safety layer comes from its own filter, so it is available
        # whatever the pose source does with the compass.
        self._compass = CompassFilter(config.fusion)
        self.trajectory: list[tuple[int, Pose2D]] | None = [] if keep_trajectory else None
        self.scans = 0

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
        return self.pose_source.on_scan(beams, self.grid, self.config.laser_mount)

    def integrate(self, beams: Beams, pose: Pose2D, covariance: Covariance | None = None) -> MapUpdate:
        """Second half of :meth:`on_scan`: integrate the beams seen from ``pose`` into the grid."""
        change = self.grid.integrate(sensor_pose(pose, self.config.laser_mount), beams)
        self.scans += 1
        if self.trajectory is not None:
            self.trajectory.append((beams.stamp_ns, pose))
        return MapUpdate(beams.stamp_ns, pose, change, covariance)
