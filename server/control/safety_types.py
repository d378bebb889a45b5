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
        ):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"safety.{name}: expected a positive number, got {value!r}")
        if self.ir_stop_distance_m < 0:
            raise ValueError("safety.ir_stop_distance_m: expected >= 0")


@dataclass(frozen=True, slots=True)
class TrackCommand:
    """What the PLC should be told now.

    Attributes:
        left_mps, right_mps: track speed setpoints.
        heartbeat: True while a fresh operator command stream exists; the PLC driver only
            advances its heartbeat counter while this is True.
        enabled: False while the e-stop is latched (the PLC's enable/e-stop register).
    """

    left_mps: float
    right_mps: float
    heartbeat: bool
    enabled: bool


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
    ``linear_mps``/``angular_radps`` are the output after all limits.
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


class SafetyListener(Protocol):
    """Receives safety events."""

    def on_safety_event(self, event: SafetyEvent) -> None:
        """Called once per event, in order."""
