"""Compass filtering and the paper's heading fusion (seed paper section 2.4).

The heading change of each odometry period is the lambda-weighted mix

    dtheta = lambda * dtheta_compass + (1 - lambda) * dtheta_encoders

The compass yaw is filtered first. The filter works on an *unwrapped* yaw: each reading
contributes its innovation ``wrap(yaw - estimate)``, so a reading of +179 deg after -179
deg is a 2 deg step, not a 358 deg one. A reading whose innovation exceeds what the robot
can turn in the elapsed time (plus a noise margin) is a spike and is rejected; after
``max_rejects`` consecutive rejections the filter accepts the new heading (a real jump,
e.g. after a magnetic disturbance ends, or a bad first reading) rather than locking up;
the fusion treats such a jump as a new compass reference, not as a turn.

Pitch and roll pass through unfiltered: the safety layer watches them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mapping.types import CompassSample, wrap_angle


@dataclass(frozen=True, slots=True)
class FusionConfig:
    """Compass weighting and filter settings.

    The paper gives the weighting but no value for lambda; 0.5 trusts the compass and the
    encoders equally.
    """

    #: lambda: weight of the compass heading change, in [0, 1].
    compass_weight: float = 0.5
    #: Exponential smoothing factor of the compass filter in (0, 1]; 1 = no smoothing.
    smoothing: float = 0.5
    #: Innovation allowed on top of the turn the rate limit permits.
    spike_threshold_rad: float = 0.35
    #: Fastest plausible turn rate of the robot.
    max_yaw_rate_radps: float = 2.0
    #: After this many consecutive rejected readings the filter jumps to the new heading.
    max_rejects: int = 5
    #: A compass reading older than this is ignored by the fusion (encoders only).
    compass_timeout_s: float = 1.0

    def __post_init__(self) -> None:
        self.check()

    def check(self) -> None:
        """Raise ``ValueError`` naming the field when a value is out of range."""
        if not 0.0 <= self.compass_weight <= 1.0:
            raise ValueError(f"compass_weight: expected a number in [0, 1], got {self.compass_weight}")
        if not 0.0 < self.smoothing <= 1.0:
            raise ValueError(f"smoothing: expected a number in (0, 1], got {self.smoothing}")
        for name in ("spike_threshold_rad", "max_yaw_rate_radps", "compass_timeout_s"):
            value = getattr(self, name)
            if not value > 0:
                raise ValueError(f"{name}: expected a positive number, got {value:g}")
        if self.max_rejects < 1:
            raise ValueError(f"max_rejects: expected a positive integer, got {self.max_rejects}")


@dataclass(frozen=True, slots=True)
class Attitude:
    """Latest pitch and roll (radians, passed through unfiltered) and the filtered yaw."""

    stamp_ns: int
    pitch_rad: float
    roll_rad: float
    yaw_rad: float


class CompassFilter:
    """Spike-rejecting exponential filter of the compass yaw, safe across +-pi."""

    def __init__(self, cfg: FusionConfig) -> None:
        self._cfg = cfg
        self._unwrapped: float | None = None
        self._last_stamp_ns = 0
        self._rejects = 0
        self.rejected = 0
        #: How often the filter gave up on its estimate and jumped to a persistent reading.
        self.jumps = 0
        self.attitude: Attitude | None = None

    @property
    def unwrapped_yaw_rad(self) -> float | None:
        """The filtered yaw without wrapping (continuous across +-pi), None before any reading."""
        return self._unwrapped

    @property
    def rejecting(self) -> bool:
        """True while the latest reading(s) were rejected and the estimate is on hold."""
        return self._rejects > 0

    @property
    def last_stamp_ns(self) -> int:
        """Stamp of the last accepted reading."""
        return self._last_stamp_ns

    def update(self, sample: CompassSample) -> bool:
        """Consume one reading; return False when it was rejected as a spike."""
        cfg = self._cfg
        if not all(math.isfinite(v) for v in (sample.yaw_rad, sample.pitch_rad, sample.roll_rad)):
            self.rejected += 1
            return False
        estimate = self._unwrapped
        if estimate is None:
            self._accept(sample, sample.yaw_rad)
            return True
        innovation = wrap_angle(sample.yaw_rad - wrap_angle(estimate))
        dt_s = max(0.0, (sample.stamp_ns - self._last_stamp_ns) * 1e-9)
        allowed = cfg.spike_threshold_rad + cfg.max_yaw_rate_radps * dt_s
        if abs(innovation) > allowed:
            self._rejects += 1
            self.rejected += 1
            if self._rejects < cfg.max_rejects:
                return False
            # A persistent change is real: take it whole. It is a new compass reference,
            # not a turn (the robot cannot have turned that fast), see HeadingFusion.
            self.jumps += 1
            self._accept(sample, estimate + innovation)
            return True
        self._accept(sample, estimate + cfg.smoothing * innovation)
        return True

    def _accept(self, sample: CompassSample, unwrapped: float) -> None:
        self._unwrapped = unwrapped
        self._last_stamp_ns = sample.stamp_ns
        self._rejects = 0
        self.attitude = Attitude(sample.stamp_ns, sample.pitch_rad, sample.roll_rad, wrap_angle(unwrapped))


def fuse_heading_change(
    dtheta_compass_rad: float, dtheta_encoders_rad: float, compass_weight: float
) -> float:
    """The paper's lambda-weighted mix of the two heading changes."""
    return compass_weight * dtheta_compass_rad + (1.0 - compass_weight) * dtheta_encoders_rad


class HeadingFusion:
    """Fuses each odometry period's heading change with the compass's change over that period.

    Feed compass readings with :meth:`on_compass`; call :meth:`fuse` once per odometry step
    with the encoder heading change and the step's stamp. Without a fresh compass reading
    (none yet, or older than ``compass_timeout_s``) the encoder change passes unchanged.
    """

    def __init__(self, cfg: FusionConfig) -> None:
        self._cfg = cfg
        self.filter = CompassFilter(cfg)
        self._yaw_at_last_step: float | None = None
        self._jumps_at_last_step = 0
        self._encoders_while_rejecting = 0.0
        self._compass_while_rejecting = 0.0

    def on_compass(self, sample: CompassSample) -> bool:
        """Filter one compass reading; False when rejected."""
        return self.filter.update(sample)

    def fuse(self, dtheta_encoders_rad: float, stamp_ns: int) -> float:
        """Return the fused heading change of the period ending at ``stamp_ns``."""
        yaw = self.filter.unwrapped_yaw_rad
        fresh = yaw is not None and stamp_ns - self.filter.last_stamp_ns <= int(
            self._cfg.compass_timeout_s * 1e9
        )
        previous = self._yaw_at_last_step
        self._yaw_at_last_step = yaw if fresh else None
        jumped = self.filter.jumps != self._jumps_at_last_step
        self._jumps_at_last_step = self.filter.jumps
        weight = self._cfg.compass_weight
        if jumped:
            # The held estimate the rejected readings were compared with was wrong, so the
            # "no compass turn" it contributed while rejecting was too: redo those periods
            # with the encoders alone. The jump itself is a new reference, not a turn.
            correction = weight * (self._encoders_while_rejecting - self._compass_while_rejecting)
            self._encoders_while_rejecting = self._compass_while_rejecting = 0.0
            return dtheta_encoders_rad + correction
        if not fresh or previous is None or yaw is None:
            # No usable compass change over this period (none yet, or stale).
            return dtheta_encoders_rad
        dtheta_compass = yaw - previous
        if self.filter.rejecting:
            self._encoders_while_rejecting += dtheta_encoders_rad
            self._compass_while_rejecting += dtheta_compass
        else:
            self._encoders_while_rejecting = self._compass_while_rejecting = 0.0
        return fuse_heading_change(dtheta_compass, dtheta_encoders_rad, weight)
