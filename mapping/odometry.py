"""Encoder odometry (seed paper section 2.2): pulse counts -> track distances -> dS, dtheta.

    S_L = (1 - k_L) 2 pi (N_L / p) r,   S_R = (1 - k_R) 2 pi (N_R / p) r
    dS = (S_R + S_L) / 2,               dtheta = (S_R - S_L) / B

The PLC reports cumulative counters that wrap at ``counter_bits`` (32 by default); the
pulse count N of a period is the signed difference modulo 2**bits, so a wrap between two
polls is not a huge jump.
"""

from __future__ import annotations

from dataclasses import dataclass

from mapping.kinematics import KinematicsConfig, arc_step
from mapping.types import EncoderSample, Pose2D


def count_delta(previous: int, current: int, bits: int = 32) -> int:
    """Signed difference ``current - previous`` of two wrapping counters.

    Both values are taken modulo 2**bits (signed or unsigned readings work alike); the
    result is in [-2**(bits-1), 2**(bits-1)).
    """
    modulus = 1 << bits
    half = modulus >> 1
    return (current - previous + half) % modulus - half


@dataclass(frozen=True, slots=True)
class OdometryStep:
    """Motion over one encoder period: travelled distance and CCW heading change."""

    stamp_ns: int
    dt_ns: int
    ds_m: float
    dtheta_rad: float


def track_distances(n_left: int, n_right: int, cfg: KinematicsConfig) -> tuple[float, float]:
    """S_L, S_R in metres from the pulse counts of one period (signs applied, slip removed)."""
    per_tick = cfg.metres_per_tick
    s_left = (1.0 - cfg.slip_left) * per_tick * cfg.left_count_sign * n_left
    s_right = (1.0 - cfg.slip_right) * per_tick * cfg.right_count_sign * n_right
    return s_left, s_right


def odometry_increment(n_left: int, n_right: int, cfg: KinematicsConfig) -> tuple[float, float]:
    """``(dS_m, dtheta_rad)`` for the pulse counts of one period."""
    s_left, s_right = track_distances(n_left, n_right, cfg)
    return 0.5 * (s_right + s_left), (s_right - s_left) / cfg.effective_tread_m


class EncoderOdometry:
    """Turns a stream of cumulative encoder samples into odometry steps and a dead-reckoned pose.

    Call :meth:`update` with each sample in time order. The first sample only sets the
    reference counts and returns None.
    """

    def __init__(self, cfg: KinematicsConfig, start: Pose2D | None = None) -> None:
        self._cfg = cfg
        self._last: EncoderSample | None = None
        self.pose = start if start is not None else Pose2D(0.0, 0.0, 0.0)
        self.distance_m = 0.0

    def update(self, sample: EncoderSample) -> OdometryStep | None:
        """Consume one sample; return the motion since the previous one (None for the first)."""
        last = self._last
        self._last = sample
        if last is None:
            return None
        bits = self._cfg.counter_bits
        n_left = count_delta(last.left_count, sample.left_count, bits)
        n_right = count_delta(last.right_count, sample.right_count, bits)
        ds, dtheta = odometry_increment(n_left, n_right, self._cfg)
        self.pose = arc_step(self.pose, ds, dtheta)
        self.distance_m += abs(ds)
        return OdometryStep(sample.stamp_ns, sample.stamp_ns - last.stamp_ns, ds, dtheta)
