"""The safety supervisor's sensor guards: infrared, tip (pitch/roll, stair mode), the
compass-lost fallback and device faults (a mixin of
:class:`server.control.safety.SafetySupervisor`, kept apart so each file stays small).

* Infrared guard: no motion toward an obstacle closer than ``ir_stop_distance_m`` (turning
  in place and moving away stay allowed); an obstacle appearing stops that motion at once.
* Tip guard: past the pitch/roll limits the tracks and arms stop and an alarm is raised;
  stair mode raises the pitch limit. Past the *warning* limit arm motions that reduce the
  tip margin are refused (``server.control.safety_arms``).
* Guards fail safe: no attitude for ``attitude_timeout_s`` is a lost compass (speed limited,
  no stair mode or arm motion); a device needed for safe driving is faulted until it has
  connected, and while it is lost or reports a fault.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from server.control.safety_arms import ArmIntent, ArmState
from server.control.safety_types import SafetyConfig

NS_PER_S = 1_000_000_000


@dataclass(slots=True)
class MotionTarget:
    linear_mps: float = 0.0
    angular_radps: float = 0.0


@dataclass(slots=True)
class GuardFlags:
    tip: bool = False
    ir_front: bool = False
    ir_rear: bool = False
    attitude_lost: bool = True
    faults: set[str] = field(default_factory=set)


def clamp_speed(value: float, limit: float) -> float:
    if not math.isfinite(value):
        return 0.0
    return max(-limit, min(limit, value))


class SensorGuards:
    """The guard inputs and checks; the supervisor holds the state they use."""

    _cfg: SafetyConfig
    _clock: Callable[[], int]
    _guards: GuardFlags
    _target: MotionTarget
    _out: MotionTarget
    _arms: ArmState
    _stair_mode: bool
    _attitude_ns: int | None
    _pitch_roll: tuple[float, float]
    _ir_distances: tuple[float | None, ...]
    _ir_bearings: tuple[float, ...]

    # Provided by the supervisor.
    def _trip(self) -> None:
        raise NotImplementedError

    def _arm_hold(self) -> None:
        raise NotImplementedError

    def _emit(self, kind: str, message: str, user: str | None = None) -> None:
        raise NotImplementedError

    # ----------------------------------------------------------------- inputs
    def on_ir(self, distances_m: Sequence[float | None], bearings_rad: Sequence[float]) -> None:
        """Update the infrared ring: one distance per sensor (None = nothing in range;
        pass 0.0 for a "too near" reading) and each sensor's bearing in the robot frame."""
        if len(distances_m) != len(bearings_rad):
            raise ValueError("on_ir: one bearing per distance")
        self._ir_distances = tuple(distances_m)
        self._ir_bearings = tuple(bearings_rad)
        front = rear = False
        sector = self._cfg.ir_front_sector_rad
        for dist, bearing in zip(self._ir_distances, self._ir_bearings, strict=True):
            if dist is None or dist >= self._cfg.ir_stop_distance_m:
                continue
            b = math.atan2(math.sin(bearing), math.cos(bearing))
            if abs(b) <= sector:
                front = True
            if abs(b) >= math.pi - sector:
                rear = True
        self._set_guard("ir_front", front, "obstacle ahead within the infrared stop distance")
        self._set_guard("ir_rear", rear, "obstacle behind within the infrared stop distance")
        self._apply_guards_to_target()

    def on_attitude(self, pitch_rad: float, roll_rad: float) -> None:
        """Update pitch and roll for the tip guard (and the compass-lost timeout)."""
        self._attitude_ns = self._clock()
        self._pitch_roll = (pitch_rad, roll_rad)
        self._update_attitude(self._attitude_ns)
        pitch_limit = self._pitch_limit()
        if self._guards.tip:
            hyst = self._cfg.tip_hysteresis_rad
            tip = abs(pitch_rad) > pitch_limit - hyst or abs(roll_rad) > self._cfg.roll_limit_rad - hyst
        else:
            tip = abs(pitch_rad) > pitch_limit or abs(roll_rad) > self._cfg.roll_limit_rad
        if not (math.isfinite(pitch_rad) and math.isfinite(roll_rad)):
            tip = True
        if tip != self._guards.tip:
            self._guards.tip = tip
            self._trip()
            if tip:
                self._emit(
                    "tip_alarm",
                    f"tip alarm: pitch {math.degrees(pitch_rad):.1f} deg, roll "
                    f"{math.degrees(roll_rad):.1f} deg (limits {math.degrees(pitch_limit):.0f}/"
                    f"{math.degrees(self._cfg.roll_limit_rad):.0f} deg)",
                )
            else:
                self._emit("tip_clear", "attitude back within limits; release the deadman before driving")

    def on_arm_angles(self, front_rad: float, rear_rad: float) -> None:
        """The arm angles the PLC reports (for holds and the tip-margin rule)."""
        self._arms.angles = (front_rad, rear_rad)

    def set_stair_mode(self, on: bool, user: str) -> str | None:
        """Stair mode raises the pitch limit of the tip guard. Refused (reason returned)
        while the compass is lost."""
        self._update_attitude(self._clock())
        if on and self._guards.attitude_lost:
            return "stair mode refused: attitude unknown (compass lost)"
        if on != self._stair_mode:
            self._stair_mode = on
            self._emit("stair_mode", f"stair mode {'on' if on else 'off'}", user)
        return None

    def on_device_fault(self, device: str, faulted: bool) -> None:
        """A device needed for safe driving (laser, PLC) faulted or recovered."""
        if faulted and device not in self._guards.faults:
            self._guards.faults.add(device)
            self._trip()
            self._emit("device_fault", f"{device} faulted: tracks and arms stopped")
        elif not faulted and device in self._guards.faults:
            self._guards.faults.discard(device)
            self._trip()
            self._emit("device_recovered", f"{device} recovered; release the deadman before driving")

    def _speed_limits(self) -> tuple[float, float]:
        cfg = self._cfg
        if self._guards.attitude_lost:
            return (
                min(cfg.max_linear_mps, cfg.attitude_lost_max_linear_mps),
                min(cfg.max_angular_radps, cfg.attitude_lost_max_angular_radps),
            )
        return cfg.max_linear_mps, cfg.max_angular_radps

    def _update_attitude(self, now: int) -> None:
        timeout_ns = int(self._cfg.attitude_timeout_s * NS_PER_S)
        lost = self._attitude_ns is None or now - self._attitude_ns > timeout_ns
        if lost != self._guards.attitude_lost:
            self._guards.attitude_lost = lost
            if lost:
                self._arm_hold()
                self._emit(
                    "attitude_lost",
                    "no attitude from the compass: speed limited, no stair mode or arm motion",
                )
            else:
                self._emit("attitude_back", "attitude from the compass again")

    def _pitch_limit(self) -> float:
        return self._cfg.stair_pitch_limit_rad if self._stair_mode else self._cfg.pitch_limit_rad

    def _tip_warning(self) -> bool:
        if self._attitude_ns is None:
            return True
        pitch, roll = self._pitch_roll
        m = self._cfg.tip_warning_margin_rad
        return abs(pitch) > self._pitch_limit() - m or abs(roll) > self._cfg.roll_limit_rad - m

    def _tip_margin_ok(self, intent: ArmIntent) -> bool:
        return not self._tip_warning() or self._arms.toward_flat(intent)

    def _blocking_reasons(self) -> tuple[str, ...]:
        reasons: list[str] = []
        if self._guards.tip:
            reasons.append("tip alarm")
        reasons.extend(f"{d} fault" for d in sorted(self._guards.faults))
        return tuple(reasons)

    def _apply_guards_to_target(self) -> None:
        # The infrared guard removes only the motion component toward the obstacle, at once.
        if self._guards.ir_front and self._target.linear_mps > 0.0:
            self._target.linear_mps = 0.0
            self._out.linear_mps = min(self._out.linear_mps, 0.0)
        if self._guards.ir_rear and self._target.linear_mps < 0.0:
            self._target.linear_mps = 0.0
            self._out.linear_mps = max(self._out.linear_mps, 0.0)

    def _set_guard(self, name: str, value: bool, message: str) -> None:
        if getattr(self._guards, name) != value:
            setattr(self._guards, name, value)
            self._emit(name if value else f"{name}_clear", message if value else f"{message}: cleared")
