"""The safety supervisor: the last software gate between an operator's browser and the tracks.

It is sans-I/O and clock-driven: the runtime feeds it drive requests, sensor readings and
device faults, and calls :meth:`SafetySupervisor.tick` at a fixed rate (>= 50 Hz) and after
every accepted drive request; ``tick`` returns the :class:`TrackCommand` to write to the PLC.

Rules (the robot moves; every one of these is enforced here, never trusted from a browser):

* Only the lease holder drives (the caller says so with ``holder_ok``).
* A drive request carries a deadman flag and a sequence number. Without the deadman the
  target is zero. A sequence number not newer than the last one is refused (replay/reorder).
* Watchdog: if no fresh drive request arrives for ``watchdog_s`` the tracks are commanded to
  zero at once and the PLC heartbeat stops, so the PLC's own watchdog trips as well.
* The e-stop latches; any client may press it. Only an operator resets it, and a reset never
  restarts motion: after a reset (and after any guard trip) motion needs the deadman to be
  released first (a request without deadman, or a pause longer than the watchdog period).
* Speed is clamped to the configured limits; acceleration is limited when speeding up,
  while slowing down and stopping are immediate.
* Infrared guard: no motion toward an obstacle closer than ``ir_stop_distance_m`` (turning in
  place and moving away stay allowed).
* Tip guard: past the pitch/roll limits the tracks stop and an alarm is raised; stair mode
  raises the pitch limit.
* A faulted laser or PLC stops the tracks until it recovers (then re-arm as above).

Every state change is reported as a :class:`SafetyEvent` to the listener.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

from server.control.safety_types import (
    SafetyConfig,
    SafetyEvent,
    SafetyListener,
    SafetyState,
    TrackCommand,
)

__all__ = [
    "SafetyConfig",
    "SafetyEvent",
    "SafetyListener",
    "SafetyState",
    "SafetySupervisor",
    "TrackCommand",
]

NS_PER_S = 1_000_000_000


@dataclass(slots=True)
class _Target:
    linear_mps: float = 0.0
    angular_radps: float = 0.0


@dataclass(slots=True)
class _Guards:
    tip: bool = False
    ir_front: bool = False
    ir_rear: bool = False
    faults: set[str] = field(default_factory=set)


def _clamp(value: float, limit: float) -> float:
    if not math.isfinite(value):
        return 0.0
    return max(-limit, min(limit, value))


class SafetySupervisor:
    """Turns operator requests and sensor state into safe track commands.

    Call order: construct; feed ``drive``/``estop``/``on_*`` as they happen; call ``tick``
    at >= 50 Hz (and after each accepted ``drive``) and write its result to the PLC.
    """

    def __init__(
        self,
        config: SafetyConfig,
        clock: Callable[[], int],
        listener: SafetyListener | None = None,
    ) -> None:
        config.check()
        self._cfg = config
        self._clock = clock
        self._listener = listener
        self._target = _Target()
        self._out = _Target()
        self._guards = _Guards()
        self._estop = False
        self._estop_reason: str | None = None
        self._stair_mode = False
        self._armed = True
        self._last_seq: int | None = None
        self._last_cmd_ns: int | None = None
        self._last_tick_ns: int | None = None
        self._watchdog_tripped = False
        self._ir_distances: tuple[float | None, ...] = ()
        self._ir_bearings: tuple[float, ...] = ()

    # ----------------------------------------------------------------- inputs
    def drive(
        self,
        holder_ok: bool,
        seq: int,
        deadman: bool,
        linear_mps: float,
        angular_radps: float,
        user: str,
    ) -> str | None:
        """Offer a drive request. Returns None if accepted, else the refusal reason.

        An accepted request without the deadman sets a zero target (and re-arms motion
        after a trip); it still counts as fresh for the watchdog.
        """
        if not holder_ok:
            return "not the control lease holder"
        if self._last_seq is not None and seq <= self._last_seq:
            return f"stale sequence number {seq} (last {self._last_seq})"
        now = self._clock()
        if not self._armed and (self._last_cmd_ns is None or now - self._last_cmd_ns > self._watchdog_ns()):
            # A pause longer than the watchdog period (or a new operator) means the deadman
            # was let go since the trip.
            self._rearm(user, "deadman released (pause)")
        self._last_seq = seq
        self._last_cmd_ns = now
        if self._watchdog_tripped:
            self._watchdog_tripped = False
            self._emit("watchdog_clear", "fresh drive commands again", user)
        if not deadman:
            self._target = _Target()
            if not self._armed:
                self._rearm(user, "deadman released")
            return None
        if self._estop:
            self._target = _Target()
            return "e-stop latched"
        blocked = self._blocking_reasons()
        if blocked:
            self._target = _Target()
            return "motion blocked: " + ", ".join(blocked)
        if not self._armed:
            self._target = _Target()
            return "release the deadman before driving again"
        self._target = _Target(
            _clamp(linear_mps, self._cfg.max_linear_mps),
            _clamp(angular_radps, self._cfg.max_angular_radps),
        )
        return None

    def estop(self, user: str | None, reason: str) -> None:
        """Latch the e-stop (any client may). Stops the tracks at once."""
        self._target = _Target()
        self._out = _Target()
        if not self._estop:
            self._estop = True
            self._estop_reason = reason
            self._emit("estop", f"e-stop pressed: {reason}", user)
        self._disarm()

    def reset_estop(self, user: str, role: str) -> str | None:
        """Reset a latched e-stop. Operators only; never restarts motion."""
        if role != "operator":
            return "only an operator may reset the e-stop"
        if not self._estop:
            return "e-stop is not latched"
        self._estop = False
        self._estop_reason = None
        self._target = _Target()
        self._out = _Target()
        self._disarm()
        self._emit("estop_reset", "e-stop reset; release the deadman before driving", user)
        return None

    def on_operator_lost(self, user: str) -> None:
        """The lease holder's socket closed or its tab was hidden: stop now."""
        self._target = _Target()
        self._out = _Target()
        self._last_seq = None
        self._last_cmd_ns = None
        self._emit("operator_lost", f"operator {user} lost: tracks stopped", user)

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
        """Update pitch and roll for the tip guard."""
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
            if tip:
                self._stop_and_disarm()
                self._emit(
                    "tip_alarm",
                    f"tip alarm: pitch {math.degrees(pitch_rad):.1f} deg, roll "
                    f"{math.degrees(roll_rad):.1f} deg (limits {math.degrees(pitch_limit):.0f}/"
                    f"{math.degrees(self._cfg.roll_limit_rad):.0f} deg)",
                )
            else:
                self._emit("tip_clear", "attitude back within limits")

    def set_stair_mode(self, on: bool, user: str) -> None:
        """Stair mode raises the pitch limit of the tip guard."""
        if on != self._stair_mode:
            self._stair_mode = on
            self._emit("stair_mode", f"stair mode {'on' if on else 'off'}", user)

    def on_device_fault(self, device: str, faulted: bool) -> None:
        """A device needed for safe driving (laser, PLC) faulted or recovered."""
        if faulted and device not in self._guards.faults:
            self._guards.faults.add(device)
            self._stop_and_disarm()
            self._emit("device_fault", f"{device} faulted: tracks stopped")
        elif not faulted and device in self._guards.faults:
            self._guards.faults.discard(device)
            self._emit("device_recovered", f"{device} recovered")

    # ----------------------------------------------------------------- output
    def tick(self) -> TrackCommand:
        """Advance the ramp and the watchdog; return what to send to the PLC now."""
        now = self._clock()
        dt_s = 0.0 if self._last_tick_ns is None else max(0.0, (now - self._last_tick_ns) / NS_PER_S)
        self._last_tick_ns = now
        fresh = self._last_cmd_ns is not None and now - self._last_cmd_ns <= self._watchdog_ns()
        if not fresh:
            if self._last_cmd_ns is not None and not self._watchdog_tripped:
                self._watchdog_tripped = True
                if self._out.linear_mps != 0.0 or self._out.angular_radps != 0.0 or self._target_moving():
                    self._emit("watchdog", "no fresh drive command: tracks stopped, heartbeat stopped")
            self._target = _Target()
            self._out = _Target()
        if self._estop or self._blocking_reasons():
            self._target = _Target()
            self._out = _Target()
        self._apply_guards_to_target()
        self._out = _Target(
            self._ramp(self._out.linear_mps, self._target.linear_mps, self._cfg.max_linear_accel_mps2, dt_s),
            self._ramp(
                self._out.angular_radps, self._target.angular_radps, self._cfg.max_angular_accel_radps2, dt_s
            ),
        )
        half = self._cfg.tread_m / 2.0
        left = self._out.linear_mps - self._out.angular_radps * half
        right = self._out.linear_mps + self._out.angular_radps * half
        return TrackCommand(left, right, heartbeat=fresh and not self._estop, enabled=not self._estop)

    @property
    def state(self) -> SafetyState:
        """A snapshot of the supervisor's state."""
        reasons = list(self._blocking_reasons())
        if self._estop:
            reasons.insert(0, "e-stop latched")
        if not self._armed:
            reasons.append("release the deadman")
        if self._guards.ir_front:
            reasons.append("infrared: obstacle ahead")
        if self._guards.ir_rear:
            reasons.append("infrared: obstacle behind")
        return SafetyState(
            estop=self._estop,
            estop_reason=self._estop_reason,
            reasons=tuple(reasons),
            stair_mode=self._stair_mode,
            armed=self._armed,
            linear_mps=self._out.linear_mps,
            angular_radps=self._out.angular_radps,
            pitch_limit_rad=self._pitch_limit(),
            roll_limit_rad=self._cfg.roll_limit_rad,
            max_linear_mps=self._cfg.max_linear_mps,
            max_angular_radps=self._cfg.max_angular_radps,
        )

    @property
    def config(self) -> SafetyConfig:
        """The limits in force."""
        return self._cfg

    def with_limits(self, **changes: float) -> None:
        """Replace some limits at run time (validated)."""
        cfg = replace(self._cfg, **changes)
        cfg.check()
        self._cfg = cfg

    # ---------------------------------------------------------------- helpers
    def _watchdog_ns(self) -> int:
        return int(self._cfg.watchdog_s * NS_PER_S)

    def _pitch_limit(self) -> float:
        return self._cfg.stair_pitch_limit_rad if self._stair_mode else self._cfg.pitch_limit_rad

    def _blocking_reasons(self) -> tuple[str, ...]:
        reasons: list[str] = []
        if self._guards.tip:
            reasons.append("tip alarm")
        reasons.extend(f"{d} fault" for d in sorted(self._guards.faults))
        return tuple(reasons)

    def _target_moving(self) -> bool:
        return self._target.linear_mps != 0.0 or self._target.angular_radps != 0.0

    def _apply_guards_to_target(self) -> None:
        # The infrared guard removes only the motion component toward the obstacle.
        if self._guards.ir_front and self._target.linear_mps > 0.0:
            self._target.linear_mps = 0.0
            self._out.linear_mps = min(self._out.linear_mps, 0.0)
        if self._guards.ir_rear and self._target.linear_mps < 0.0:
            self._target.linear_mps = 0.0
            self._out.linear_mps = max(self._out.linear_mps, 0.0)

    @staticmethod
    def _ramp(current: float, target: float, accel: float, dt_s: float) -> float:
        # Slowing down (toward zero or reversing through zero) is immediate; speeding up is
        # limited by the acceleration bound.
        if abs(target) <= abs(current) and (target == 0.0 or (target > 0) == (current > 0)):
            return target
        if current != 0.0 and (target > 0) != (current > 0):
            current = 0.0
        step = accel * dt_s
        if target > current:
            return min(target, current + step)
        return max(target, current - step)

    def _stop_and_disarm(self) -> None:
        self._target = _Target()
        self._out = _Target()
        self._disarm()

    def _disarm(self) -> None:
        self._armed = False

    def _rearm(self, user: str, why: str) -> None:
        self._armed = True
        self._emit("armed", f"motion re-armed: {why}", user)

    def _set_guard(self, name: str, value: bool, message: str) -> None:
        if getattr(self._guards, name) != value:
            setattr(self._guards, name, value)
            self._emit(name if value else f"{name}_clear", message if value else f"{message}: cleared")

    def _emit(self, kind: str, message: str, user: str | None = None) -> None:
        if self._listener is not None:
            self._listener.on_safety_event(SafetyEvent(self._clock(), kind, message, user))
