"""Tracked-robot kinematics (seed paper sections 2.1-2.2).

The robot is a differential drive on two tracks. With theoretical (commanded) track speeds
v_L, v_R and slip rates k_L = (v_L - v'_L)/v_L, k_R = (v_R - v'_R)/v_R the body moves at

    v     = 1/2 [v_L (1 - k_L) + v_R (1 - k_R)]
    omega = [v_R (1 - k_R) - v_L (1 - k_L)] / B

where B is the effective tread between the track centre lines. The paper writes the divisor
as "D 2b" with the operator lost in extraction, so B is one calibrated parameter; by default
it is derived as D - b (body width minus one track width: the distance between the centre
lines of two tracks flush with the body sides).

The arc model advances a pose by a travelled distance dS and a heading change dtheta along a
circular arc, with the straight-line limit for dtheta -> 0 handled without a division.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mapping.types import Pose2D, wrap_angle


@dataclass(frozen=True, slots=True)
class KinematicsConfig:
    """Drive geometry and encoder parameters.

    The paper gives the body width (0.5 m of a 100 x 50 x 40 cm robot) but neither the
    wheel radius, the track width nor the encoder resolution; those defaults are
    placeholders to calibrate on the real robot.
    """

    #: r: radius of the drive wheels wrapped with the rubber tracks.
    wheel_radius_m: float = 0.1
    #: p: encoder pulses per wheel revolution.
    encoder_ticks_per_rev: int = 2000
    #: D: width of the robot body (paper: 50 cm).
    body_width_m: float = 0.5
    #: b: width of one track.
    track_width_m: float = 0.1
    #: B: effective tread between the track centre lines; 0 means derive it as D - b.
    tread_m: float = 0.0
    #: k_L, k_R: slip rates of the left and right track, in [0, 1).
    slip_left: float = 0.0
    slip_right: float = 0.0
    #: +1 or -1: sign that makes each counter increase when its track drives forward.
    left_count_sign: int = 1
    right_count_sign: int = 1
    #: Width of the hardware counters; differences are taken modulo 2**counter_bits.
    counter_bits: int = 32

    @property
    def effective_tread_m(self) -> float:
        """B: the configured tread, or D - b when none is configured."""
        return self.tread_m if self.tread_m > 0.0 else self.body_width_m - self.track_width_m

    @property
    def metres_per_tick(self) -> float:
        """Track travel per encoder pulse without slip: 2 pi r / p."""
        return 2.0 * math.pi * self.wheel_radius_m / self.encoder_ticks_per_rev

    def __post_init__(self) -> None:
        self.check()

    def check(self) -> None:
        """Raise ``ValueError`` naming the field when a value is out of range."""
        positive = {
            "wheel_radius_m": self.wheel_radius_m,
            "encoder_ticks_per_rev": self.encoder_ticks_per_rev,
            "body_width_m": self.body_width_m,
        }
        for name, value in positive.items():
            if not value > 0:
                raise ValueError(f"{name}: expected a positive number, got {value:g}")
        if self.track_width_m < 0 or self.tread_m < 0:
            raise ValueError("track_width_m and tread_m must not be negative")
        if not self.effective_tread_m > 0:
            raise ValueError(
                f"tread_m: the derived tread body_width_m - track_width_m = "
                f"{self.effective_tread_m} is not positive; set tread_m"
            )
        for name, k in (("slip_left", self.slip_left), ("slip_right", self.slip_right)):
            if not 0.0 <= k < 1.0:
                raise ValueError(f"{name}: expected a slip rate in [0, 1), got {k:g}")
        for name, sign in (
            ("left_count_sign", self.left_count_sign),
            ("right_count_sign", self.right_count_sign),
        ):
            if sign not in (1, -1):
                raise ValueError(f"{name}: expected 1 or -1, got {sign}")
        if not 8 <= self.counter_bits <= 64:
            raise ValueError(f"counter_bits: expected 8..64, got {self.counter_bits}")


def slip_rate(theoretical_mps: float, actual_mps: float) -> float:
    """k = (v - v') / v; zero when the track is commanded to stand still."""
    if theoretical_mps == 0.0:
        return 0.0
    return (theoretical_mps - actual_mps) / theoretical_mps


def body_velocity(v_left_mps: float, v_right_mps: float, cfg: KinematicsConfig) -> tuple[float, float]:
    """Body speed and turn rate from theoretical track speeds (paper eq. 1).

    Returns:
        ``(v_mps, omega_radps)``: forward speed of the centre and CCW turn rate.
    """
    left = v_left_mps * (1.0 - cfg.slip_left)
    right = v_right_mps * (1.0 - cfg.slip_right)
    return 0.5 * (left + right), (right - left) / cfg.effective_tread_m


def arc_step(pose: Pose2D, ds_m: float, dtheta_rad: float) -> Pose2D:
    """Advance ``pose`` by the arc model (paper section 2.2).

    Uses the identity (dS/dθ)[sin(θ+dθ) - sin θ] = dS cos(θ + dθ/2) sinc(dθ/2), which is
    exact and tends to the straight line dS cos θ as dθ -> 0 with no division by zero.
    The returned heading is wrapped to [-pi, pi).
    """
    half = 0.5 * dtheta_rad
    # sin(h)/h, with its Taylor series where the quotient loses precision.
    sinc = 1.0 - half * half / 6.0 if abs(half) < 1e-4 else math.sin(half) / half
    chord = ds_m * sinc
    mid = pose.theta_rad + half
    return Pose2D(
        pose.x_m + chord * math.cos(mid),
        pose.y_m + chord * math.sin(mid),
        wrap_angle(pose.theta_rad + dtheta_rad),
    )
