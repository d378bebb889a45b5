"""The simulated tracked robot: true motion from track commands, with slip and noise.

Kinematics follow the paper's model (seed-system.md, section 2.1): the motors turn the
tracks at the theoretical speeds v_L, v_R (what the encoders measure); the ground moves the
body at v'_L = v_L (1 - k_L), v'_R = v_R (1 - k_R); the heading rate is (v'_R - v'_L) / B.
Slip is a nominal rate plus an extra share while turning (skid steering scrubs the tracks)
plus a slow random walk, so encoder odometry drifts in heading, as on the real robot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mapping.types import Pose2D, wrap_angle
from sim.world import World


@dataclass(frozen=True, slots=True)
class TrackParams:
    """Drive-train parameters of the simulated robot (SI units).

    ``slip_left``/``slip_right`` are the nominal k_L, k_R; ``turn_slip`` adds
    ``turn_slip * |v_R - v_L| / (|v_L| + |v_R|)`` to both while turning;
    ``slip_walk_std`` is the stationary std of the slow slip variation (time constant
    ``slip_walk_tau_s``); ``speed_noise_std_mps`` is white noise on each track's speed.
    """

    tread_m: float = 0.4
    wheel_radius_m: float = 0.1
    encoder_ppr: int = 2000
    slip_left: float = 0.02
    slip_right: float = 0.04
    turn_slip: float = 0.05
    slip_walk_std: float = 0.004
    slip_walk_tau_s: float = 4.0
    speed_noise_std_mps: float = 0.01
    max_accel_mps2: float = 0.8
    max_speed_mps: float = 1.0
    body_length_m: float = 1.0
    body_width_m: float = 0.5


@dataclass(frozen=True, slots=True)
class ArmParams:
    """Track-arm actuators: angles move toward their targets at ``rate_rad_s``."""

    rate_rad_s: float = math.radians(30.0)
    min_rad: float = math.radians(-90.0)
    max_rad: float = math.radians(90.0)


def _approach(value: float, target: float, max_step: float) -> float:
    if target > value:
        return min(target, value + max_step)
    return max(target, value - max_step)


def arc_step(pose: Pose2D, ds_m: float, dtheta_rad: float) -> Pose2D:
    """Move a pose along an arc of length ``ds_m`` turning by ``dtheta_rad`` (exact)."""
    th = pose.theta_rad
    if abs(dtheta_rad) < 1e-9:
        return Pose2D(pose.x_m + ds_m * math.cos(th), pose.y_m + ds_m * math.sin(th), th)
    r = ds_m / dtheta_rad
    return Pose2D(
        pose.x_m + r * (math.sin(th + dtheta_rad) - math.sin(th)),
        pose.y_m - r * (math.cos(th + dtheta_rad) - math.cos(th)),
        wrap_angle(th + dtheta_rad),
    )


class SimRobot:
    """The robot's true state. Call ``command_*`` any time, then ``step(dt_s)`` at a fixed rate.

    Attributes (read-only by convention): ``pose`` (true T_world_robot), ``left_speed_mps``
    and ``right_speed_mps`` (track surface speeds, what the motors and encoders see),
    ``left_travel_m``/``right_travel_m`` (cumulative track surface travel),
    ``front_arm_rad``/``rear_arm_rad``, ``collided`` (the last step was blocked by a wall).
    """

    def __init__(
        self,
        world: World,
        params: TrackParams,
        arms: ArmParams,
        rng: np.random.Generator,
        pose: Pose2D | None = None,
    ) -> None:
        self.world = world
        self.params = params
        self.arms = arms
        self._rng = rng
        self.pose = pose if pose is not None else world.start_pose
        self.left_speed_mps = 0.0
        self.right_speed_mps = 0.0
        self.left_travel_m = 0.0
        self.right_travel_m = 0.0
        self.front_arm_rad = 0.0
        self.rear_arm_rad = 0.0
        self.collided = False
        self._cmd_left = 0.0
        self._cmd_right = 0.0
        self._front_target = 0.0
        self._rear_target = 0.0
        self._slip_walk_left = 0.0
        self._slip_walk_right = 0.0

    def command_tracks(self, left_mps: float, right_mps: float) -> None:
        """Set the theoretical track speeds (clamped to +-max_speed_mps)."""
        v = self.params.max_speed_mps
        self._cmd_left = max(-v, min(v, left_mps))
        self._cmd_right = max(-v, min(v, right_mps))

    def command_arms(self, front_target_rad: float, rear_target_rad: float) -> None:
        """Set the arm target angles (clamped to the arm limits)."""
        lo, hi = self.arms.min_rad, self.arms.max_rad
        self._front_target = max(lo, min(hi, front_target_rad))
        self._rear_target = max(lo, min(hi, rear_target_rad))

    def slip_rates(self) -> tuple[float, float]:
        """The current (k_L, k_R), from nominal, turning and slow-walk parts."""
        p = self.params
        vl, vr = self.left_speed_mps, self.right_speed_mps
        total = abs(vl) + abs(vr)
        turning = abs(vr - vl) / total if total > 1e-6 else 0.0
        k_l = p.slip_left + p.turn_slip * turning + self._slip_walk_left
        k_r = p.slip_right + p.turn_slip * turning + self._slip_walk_right
        return min(max(k_l, 0.0), 0.9), min(max(k_r, 0.0), 0.9)

    def step(self, dt_s: float) -> None:
        """Advance the true state by ``dt_s`` seconds."""
        p = self.params
        max_dv = p.max_accel_mps2 * dt_s
        self.left_speed_mps = _approach(self.left_speed_mps, self._cmd_left, max_dv)
        self.right_speed_mps = _approach(self.right_speed_mps, self._cmd_right, max_dv)
        if p.speed_noise_std_mps > 0.0 and (self.left_speed_mps or self.right_speed_mps):
            nl, nr = (float(n) for n in self._rng.normal(0.0, p.speed_noise_std_mps, 2))
            vl, vr = self.left_speed_mps + nl, self.right_speed_mps + nr
        else:
            vl, vr = self.left_speed_mps, self.right_speed_mps
        self._walk_slip(dt_s)
        k_l, k_r = self.slip_rates()
        # Encoders count track surface travel: what the motors turn, not what the ground gives.
        self.left_travel_m += vl * dt_s
        self.right_travel_m += vr * dt_s
        g_l, g_r = vl * (1.0 - k_l), vr * (1.0 - k_r)
        new_pose = arc_step(self.pose, 0.5 * (g_l + g_r) * dt_s, (g_r - g_l) / p.tread_m * dt_s)
        self.collided = self._blocked(new_pose)
        if not self.collided:
            self.pose = new_pose
        a = self.arms.rate_rad_s * dt_s
        self.front_arm_rad = _approach(self.front_arm_rad, self._front_target, a)
        self.rear_arm_rad = _approach(self.rear_arm_rad, self._rear_target, a)

    def encoder_counts(self) -> tuple[int, int]:
        """Cumulative (left, right) encoder pulses (unbounded; the PLC wraps them at 32 bits)."""
        scale = self.params.encoder_ppr / (2.0 * math.pi * self.params.wheel_radius_m)
        return math.floor(self.left_travel_m * scale), math.floor(self.right_travel_m * scale)

    def _walk_slip(self, dt_s: float) -> None:
        p = self.params
        if p.slip_walk_std <= 0.0:
            return
        # Ornstein-Uhlenbeck: exact discretisation keeps the stationary std at slip_walk_std.
        a = math.exp(-dt_s / p.slip_walk_tau_s)
        s = p.slip_walk_std * math.sqrt(1.0 - a * a)
        wl, wr = (float(w) for w in self._rng.normal(0.0, s, 2))
        self._slip_walk_left = a * self._slip_walk_left + wl
        self._slip_walk_right = a * self._slip_walk_right + wr

    def _blocked(self, pose: Pose2D) -> bool:
        """True if the body rectangle's corners or edge midpoints would be inside a wall."""
        hl, hw = 0.5 * self.params.body_length_m, 0.5 * self.params.body_width_m
        c, s = math.cos(pose.theta_rad), math.sin(pose.theta_rad)
        for bx, by in (
            (hl, hw),
            (hl, -hw),
            (-hl, hw),
            (-hl, -hw),
            (hl, 0.0),
            (-hl, 0.0),
            (0.0, hw),
            (0.0, -hw),
        ):
            if self.world.is_occupied(pose.x_m + c * bx - s * by, pose.y_m + s * bx + c * by):
                return True
        return False
