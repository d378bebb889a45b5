"""Pose sources: where the Mapper's robot pose comes from.

A :class:`PoseSource` consumes the proprioceptive streams (encoders, integrated odometry
poses, compass) as they arrive and, for each scan, returns the robot pose T_world_robot at
the scan's stamp plus an optional 3 x 3 covariance over (x, y, theta).

- ``"odometry"``: encoder dead reckoning with the arc model, or logged odometry poses
  interpolated to the scan stamps (the paper's pose source when there is no compass).
- ``"fused"``: the same, with each heading change mixed with the compass's (paper 2.4).
  Without compass readings it equals ``"odometry"``.
- ``"scanmatch"``: built by ``mapping.scanmatch.make_scanmatch_source(config, inner)``,
  wrapping a fused source as its prior.

Odometry-pose streams (Freiburg, CARMEN) arrive at a different rate than the scans; the
source keeps a short history and interpolates the odometry to each scan stamp (and holds
the last pose when a scan is newer than all odometry). Replay delays each scan until the
odometry has passed its stamp, so interpolation, not extrapolation, is the normal case.
"""

from __future__ import annotations

import bisect
import importlib
from collections import deque
from typing import TYPE_CHECKING, Literal, Protocol

import numpy as np
import numpy.typing as npt

from mapping.config import ConfigError, RobotConfig
from mapping.config_schema import quote
from mapping.fusion import HeadingFusion
from mapping.kinematics import arc_step
from mapping.odometry import EncoderOdometry
from mapping.types import Beams, CompassSample, EncoderSample, OdometryPoseSample, Pose2D, wrap_angle

if TYPE_CHECKING:
    from mapping.frames import LaserMount
    from mapping.grid import OccupancyGrid

#: 3 x 3 covariance of (x_m, y_m, theta_rad).
Covariance = npt.NDArray[np.float64]

#: Odometry poses kept for interpolation (the Freiburg logs have about two per scan).
ODOMETRY_HISTORY = 256
#: Encoder-integrated poses kept for interpolation (2.5 s of 20 Hz PLC polls).
ENCODER_HISTORY = 50


class PoseSource(Protocol):
    """Estimates T_world_robot from the sensor streams.

    Call the ``on_*`` methods in time order as samples arrive; call :meth:`on_scan` for
    each scan, after every proprioceptive sample up to (ideally just past) its stamp.
    """

    def on_encoders(self, sample: EncoderSample) -> None:
        """Cumulative encoder counts."""

    def on_odometry_pose(self, sample: OdometryPoseSample) -> None:
        """An already-integrated odometry pose."""

    def on_compass(self, sample: CompassSample) -> None:
        """A compass attitude reading."""

    def on_scan(
        self, beams: Beams, grid: OccupancyGrid, mount: LaserMount
    ) -> tuple[Pose2D, Covariance | None]:
        """Return the robot pose at ``beams.stamp_ns`` (and a covariance, if known).

        ``grid`` is the map before this scan is integrated; matchers align to it.
        """
        ...

    @property
    def pose(self) -> Pose2D:
        """The latest estimate of T_world_robot."""
        ...

    def set_pose(self, pose: Pose2D) -> None:
        """Re-anchor: the current pose becomes ``pose``; later motion is added to it."""


def interpolate_pose(a: Pose2D, b: Pose2D, fraction: float) -> Pose2D:
    """Linear interpolation of position and shortest-way interpolation of heading."""
    return Pose2D(
        a.x_m + fraction * (b.x_m - a.x_m),
        a.y_m + fraction * (b.y_m - a.y_m),
        wrap_angle(a.theta_rad + fraction * wrap_angle(b.theta_rad - a.theta_rad)),
    )


def _interpolate_at(stamps: deque[int], poses: deque[Pose2D], stamp_ns: int) -> Pose2D:
    """The pose at ``stamp_ns`` from sorted, non-empty histories (held at both ends)."""
    i = bisect.bisect_right(stamps, stamp_ns)
    if i >= len(stamps):
        return poses[-1]
    if i == 0:
        return poses[0]
    if stamps[i - 1] == stamp_ns:
        return poses[i - 1]  # the latest sample at exactly this stamp
    t0, t1 = stamps[i - 1], stamps[i]
    return interpolate_pose(poses[i - 1], poses[i], (stamp_ns - t0) / (t1 - t0))


class OdometryPoseSource:
    """Dead reckoning from encoders or logged odometry poses, optionally compass-fused.

    The first of the two streams to arrive drives the pose; samples of the other are
    ignored (counted in ``ignored_samples``), since adding both would count the motion
    twice. Encoder poses are interpolated to the scan stamp too when a scan is older
    than the latest encoder sample (live, the PLC poll and the laser run on their own
    clocks).

    Args:
        config: the robot configuration (kinematics and fusion sections).
        use_compass: mix the compass heading changes in (the ``"fused"`` source).
        start: the initial T_world_robot.
    """

    def __init__(self, config: RobotConfig, *, use_compass: bool, start: Pose2D | None = None) -> None:
        self._use_compass = use_compass
        self._fusion = HeadingFusion(config.fusion)
        self._encoders = EncoderOdometry(config.kinematics)
        self._pose = start if start is not None else Pose2D(0.0, 0.0, 0.0)
        self._stamps: deque[int] = deque(maxlen=ODOMETRY_HISTORY)
        self._raw: deque[Pose2D] = deque(maxlen=ODOMETRY_HISTORY)
        # The raw odometry pose that ``self._pose`` corresponds to, once any has arrived.
        self._anchor_raw: Pose2D | None = None
        self._anchor_stamp_ns = 0
        self._mode: Literal["encoders", "odometry"] | None = None
        self._encoder_stamps: deque[int] = deque(maxlen=ENCODER_HISTORY)
        self._encoder_poses: deque[Pose2D] = deque(maxlen=ENCODER_HISTORY)
        self.ignored_samples = 0

    def _claim(self, mode: Literal["encoders", "odometry"]) -> bool:
        if self._mode is None:
            self._mode = mode
        if self._mode != mode:
            self.ignored_samples += 1
            return False
        return True

    @property
    def pose(self) -> Pose2D:
        if self._anchor_raw is not None and self._raw:
            return self._advance(self._raw[-1], commit=False)
        return self._pose

    def set_pose(self, pose: Pose2D) -> None:
        self._pose = pose
        if self._raw:
            # Logged odometry: the motion before the re-anchor is not added to ``pose``.
            self._anchor_raw = self._raw[-1]
            self._anchor_stamp_ns = self._stamps[-1]
        if self._encoder_stamps:
            # Poses before the re-anchor are in the old frame: interpolate from here on.
            last = self._encoder_stamps[-1]
            self._encoder_stamps.clear()
            self._encoder_poses.clear()
            self._remember(last, pose)

    def _remember(self, stamp_ns: int, pose: Pose2D) -> None:
        if self._encoder_stamps and stamp_ns < self._encoder_stamps[-1]:
            self._encoder_stamps.clear()
            self._encoder_poses.clear()
        self._encoder_stamps.append(stamp_ns)
        self._encoder_poses.append(pose)

    def on_encoders(self, sample: EncoderSample) -> None:
        if not self._claim("encoders"):
            return
        step = self._encoders.update(sample)
        if step is None:
            if self._use_compass:
                self._fusion.fuse(0.0, sample.stamp_ns)  # sets the compass reference
            self._remember(sample.stamp_ns, self._pose)
            return
        dtheta = self._fusion.fuse(step.dtheta_rad, step.stamp_ns) if self._use_compass else step.dtheta_rad
        self._pose = arc_step(self._pose, step.ds_m, dtheta)
        self._remember(sample.stamp_ns, self._pose)

    def on_odometry_pose(self, sample: OdometryPoseSample) -> None:
        if not self._claim("odometry"):
            return
        if self._stamps and sample.stamp_ns < self._stamps[-1]:
            return  # out of order: a stale duplicate, keep the history sorted
        self._stamps.append(sample.stamp_ns)
        self._raw.append(sample.pose)
        if self._anchor_raw is None:
            self._anchor_raw = sample.pose
            self._anchor_stamp_ns = sample.stamp_ns

    def on_compass(self, sample: CompassSample) -> None:
        self._fusion.on_compass(sample)

    def on_scan(
        self, beams: Beams, grid: OccupancyGrid, mount: LaserMount
    ) -> tuple[Pose2D, Covariance | None]:
        del grid, mount
        if self._anchor_raw is not None and self._raw:
            raw = self.raw_odometry_at(beams.stamp_ns)
            if raw is not None:
                self._pose = self._advance(raw, commit=True, stamp_ns=beams.stamp_ns)
        elif self._encoder_stamps:
            return _interpolate_at(self._encoder_stamps, self._encoder_poses, beams.stamp_ns), None
        return self._pose, None

    def raw_odometry_at(self, stamp_ns: int) -> Pose2D | None:
        """The logged odometry pose interpolated to ``stamp_ns`` (held at the ends)."""
        if not self._raw:
            return None
        return _interpolate_at(self._stamps, self._raw, stamp_ns)

    def _advance(self, raw: Pose2D, *, commit: bool, stamp_ns: int = 0) -> Pose2D:
        """Apply the odometry motion from the anchor to ``raw`` to the current pose."""
        anchor = self._anchor_raw
        assert anchor is not None
        delta = raw.relative_to(anchor)
        dtheta = delta.theta_rad
        if self._use_compass and commit:
            dtheta = self._fusion.fuse(dtheta, stamp_ns)
        pose = self._pose.compose(Pose2D(delta.x_m, delta.y_m, dtheta))
        if commit:
            self._anchor_raw = raw
            self._anchor_stamp_ns = stamp_ns
        return pose

    @property
    def distance_m(self) -> float:
        """Distance driven according to the encoders (0 for odometry-pose streams)."""
        return self._encoders.distance_m


def make_pose_source(
    config: RobotConfig, pose_source: str | None = None, *, keep_trajectory: bool = True
) -> PoseSource:
    """Build the pose source named by ``pose_source`` (default: ``config.pose_source``).

    ``keep_trajectory=False`` (the live server): a ``scanmatch`` source keeps no per-scan
    trajectory, only its keyframes (``mapping.scanmatch.ScanMatchSource``).

    Raises:
        ConfigError: unknown name, or ``"scanmatch"`` when ``mapping.scanmatch`` does not
            provide ``make_scanmatch_source``.
    """
    name = pose_source or config.pose_source
    if name == "odometry":
        return OdometryPoseSource(config, use_compass=False)
    if name == "fused":
        return OdometryPoseSource(config, use_compass=True)
    if name == "scanmatch":
        try:
            module = importlib.import_module("mapping.scanmatch")
            factory = module.make_scanmatch_source
        except (ImportError, AttributeError) as exc:
            raise ConfigError(
                "pose_source: 'scanmatch' needs mapping.scanmatch.make_scanmatch_source, "
                f"which is not available ({exc})"
            ) from exc
        inner = OdometryPoseSource(config, use_compass=True)
        source: PoseSource = factory(config, inner, keep_trajectory=keep_trajectory)
        return source
    raise ConfigError(f"pose_source: expected one of 'odometry', 'fused', 'scanmatch', got {quote(name)}")
