"""Value types of the safety supervisor: its limits, its output, its events and state.

See :mod:`server.control.safety` for the rules they serve.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol


@dataclass(frozen=True, slots=True)
class SafetyConfig:
    """Limits enforced on the server.

    Attributes:
        watchdog_s: maximum age of the last drive request before the tracks stop.
        max_linear_mps: forward/backward speed limit of the robot centre.
        max_angular_radps: turn-rate limit.
        max_linear_accel_mps2: acceleration limit when speeding up.
        max_angular_accel_radps2: angular acceleration limit when turning faster.
        tread_m: effective tread between the track centre lines (turn <-> track speeds).
        ir_stop_distance_m: the infrared guard's stop distance.
        ir_front_sector_rad: half-width of the sector counted as "ahead" (and "behind").
        pitch_limit_rad: tip guard pitch limit in normal mode.
        stair_pitch_limit_rad: tip guard pitch limit in stair mode.
        roll_limit_rad: tip guard roll limit.
        tip_hysteresis_rad: how far back inside a limit the attitude must come to clear.
        max_linear_decel_mps2, max_angular_decel_radps2: the ramp for normal slowing down
            (a lower request with the deadman held, and the deadman release when
            ``ramp_release``). Hard stops (e-stop, watchdog trip, device fault, operator
            loss, tip alarm, lease change) never ramp.
        ramp_release: ramp the deadman release down at the deceleration limit (False: the
            release stops at once, like a hard stop).
        attitude_timeout_s: no attitude for longer than this (or none yet) counts as a lost
            compass: speed is limited, stair mode and arm motion are refused.
        attitude_lost_max_linear_mps, attitude_lost_max_angular_radps: the limits then.
        tip_warning_margin_rad: pitch/roll within this of its limit is past the warning
            limit: only arm motions toward flat are accepted (see ``server.control.safety``).
        arm_min_rad, arm_max_rad: accepted arm target range (both arms).
    """

    watchdog_s: float = 0.3
    max_linear_mps: float = 0.5
    max_angular_radps: float = 1.0
    max_linear_accel_mps2: float = 0.8
    max_angular_accel_radps2: float = 2.0
    tread_m: float = 0.45
    ir_stop_distance_m: float = 0.3
    ir_front_sector_rad: float = math.radians(60.0)
    pitch_limit_rad: float = math.radians(20.0)
    stair_pitch_limit_rad: float = math.radians(40.0)
    roll_limit_rad: float = math.radians(25.0)
    tip_hysteresis_rad: float = math.radians(2.0)
    max_linear_decel_mps2: float = 1.6
    max_angular_decel_radps2: float = 4.0
    ramp_release: bool = True
    attitude_timeout_s: float = 0.5
    attitude_lost_max_linear_mps: float = 0.2
    attitude_lost_max_angular_radps: float = 0.5
    tip_warning_margin_rad: float = math.radians(5.0)
    arm_min_rad: float = math.radians(-90.0)
    arm_max_rad: float = math.radians(90.0)

    def check(self) -> None:
        """Raise ValueError naming the first field that is not a positive number."""
        for name in (
            "watchdog_s",
            "max_linear_mps",
            "max_angular_radps",
            "max_linear_accel_mps2",
            "max_angular_accel_radps2",
            "tread_m",
            "pitch_limit_rad",
            "stair_pitch_limit_rad",
            "roll_limit_rad",
            "max_linear_decel_mps2",
            "max_angular_decel_radps2",
            "attitude_timeout_s",
            "attitude_lost_max_linear_mps",
            "attitude_lost_max_angular_radps",
        ):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"safety.{name}: expected a positive number, got {value!r}")
        if self.ir_stop_distance_m < 0:
            raise ValueError("safety.ir_stop_distance_m: expected >= 0")
        if not 0 <= self.tip_warning_margin_rad < min(self.pitch_limit_rad, self.roll_limit_rad):
            raise ValueError("safety.tip_warning_margin_rad: expected >= 0 and below the tip limits")
        if not (math.isfinite(self.arm_min_rad) and math.isfinite(self.arm_max_rad)):
            raise ValueError("safety.arm_min_rad/arm_max_rad: expected finite numbers")
        if not -math.pi <= self.arm_min_rad < self.arm_max_rad <= math.pi:
            raise ValueError("safety.arm_min_rad/arm_max_rad: expected -pi <= min < max <= pi")


@dataclass(frozen=True, slots=True)
class ArmCommand:
    """What the PLC should be told about the track arms now.

    Attributes:
        front_target_rad, rear_target_rad: target angles, or None (no target).
        front_jog, rear_jog: -1, 0 or +1 (move toward a limit while it lasts).
        moving: True when this command may move an arm (an operator's jog or target);
            False for a hold: jogs 0 and the targets at the angles the arms had when the
            hold began (None where the angle was never reported: the PLC holds in place).
    """

    front_target_rad: float | None = None
    rear_target_rad: float | None = None
    front_jog: int = 0
    rear_jog: int = 0
    moving: bool = False


@dataclass(frozen=True, slots=True)
class TrackCommand:
    """What the PLC should be told now.

    Attributes:
        left_mps, right_mps: track speed setpoints.
        heartbeat: True while a fresh operator command stream exists; the PLC driver only
            advances its heartbeat counter while this is True.
        enabled: False while the e-stop is latched (the PLC's enable/e-stop register).
        arms: the arm command (a hold unless an operator is moving an arm).
    """

    left_mps: float
    right_mps: float
    heartbeat: bool
    enabled: bool
    arms: ArmCommand = ArmCommand()


@dataclass(frozen=True, slots=True)
class SafetyEvent:
    """One safety-relevant event, logged and streamed in full (never coalesced)."""

    stamp_ns: int
    kind: str
    message: str
    user: str | None = None


@dataclass(frozen=True, slots=True)
class SafetyState:
    """A snapshot for the status API and the console.

    ``reasons`` lists everything currently preventing motion (empty when driving is allowed).
    ``linear_mps``/``angular_radps`` are the output after all limits; ``attitude_ok`` is
    False while the compass is lost (speed limited to ``max_linear_mps``/``max_angular_radps``,
    which then hold the reduced limits).
    """

    estop: bool
    estop_reason: str | None
    reasons: tuple[str, ...]
    stair_mode: bool
    armed: bool
    linear_mps: float
    angular_radps: float
    pitch_limit_rad: float
    roll_limit_rad: float
    max_linear_mps: float
    max_angular_radps: float
    attitude_ok: bool = True
    arms_moving: bool = False


class SafetyListener(Protocol):
    """Receives safety events."""

    def on_safety_event(self, event: SafetyEvent) -> None:
        """Called once per event, in order."""
