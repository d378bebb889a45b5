"""The safety supervisor: the last software gate between an operator's browser and the
tracks and track arms.

It is sans-I/O and clock-driven: the runtime feeds it drive and arm requests, sensor
readings and device faults, and calls :meth:`SafetySupervisor.tick` at a fixed rate
(>= 50 Hz) and after every request; ``tick`` returns the :class:`TrackCommand` (with its
:class:`ArmCommand`) to write to the PLC.

Rules (the robot moves; every one of these is enforced here, never trusted from a browser):

* Only the lease holder moves the robot (the caller says so with ``holder_ok``).
* Deadman. A drive request carries a deadman flag and a sequence number; a sequence number
  not newer than the last one is refused (replay/reorder). Without the deadman the target
  is zero: that message is the *release*. An arm request is hold-to-run: each one with a
  jog or a target is a press of the arm's deadman, and one with neither is its release.
* Watchdog. While a deadman is pressed, presses must keep coming within ``watchdog_s``;
  if they stop, that is a *trip*: tracks and arms stop at once and the PLC heartbeat stops
  when no message at all arrives within ``watchdog_s`` (so the PLC's own watchdog trips too).
  A quiet link after a release is no trip: nothing was moving.
* Re-arm only on an explicit release. After any trip (watchdog, e-stop, e-stop reset,
  device fault and its recovery, tip alarm and its clearing, operator loss, lease change)
  nothing moves until a release arrives and then a new press. At start-up the supervisor is
  disarmed as well. A pause never counts as a release.
* Hard stops are immediate. E-stop, watchdog trip, device fault, operator loss, tip alarm
  and lease change command zero at once, without a ramp, and hold the arms where they are
  (jogs 0, targets at the last reported angles). Normal speed changes are ramped
  (``max_*_accel`` speeding up, ``max_*_decel`` slowing down), and so is the deadman
  release unless ``ramp_release`` is off.
* The e-stop latches; any client may press it. Only an operator resets it, and a reset never
  restarts motion (it is a trip: release, then press).
* Speed is clamped to the configured limits.
* The sensor guards (infrared, tip and stair mode, compass lost, device faults) are in
  :mod:`server.control.safety_guards`.
* Arm targets are validated against ``arm_min_rad``..``arm_max_rad``.

Every state change is reported as a :class:`SafetyEvent` to the listener.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable

from server.control.safety_arms import ArmIntent, ArmState, check_target
from server.control.safety_guards import GuardFlags, MotionTarget, SensorGuards, clamp_speed
from server.control.safety_types import (
    ArmCommand,
    SafetyConfig,
    SafetyEvent,
    SafetyListener,
    SafetyState,
    TrackCommand,
)

__all__ = [
    "ArmCommand",
    "SafetyConfig",
    "SafetyEvent",
    "SafetyListener",
    "SafetyState",
    "SafetySupervisor",
    "TrackCommand",
]

NS_PER_S = 1_000_000_000
#: Starting from standstill the first ramp step is at least this long, so the tick right
#: after a press already commands motion (a step of ``accel * dt`` with dt ~ 0 would round
#: to a zero register and wait for the next control tick).
START_STEP_S = 0.02
#: Devices needed for safe driving; faulted until they report connected.
REQUIRED_DEVICES = ("laser", "plc")


class SafetySupervisor(SensorGuards):
    """Turns operator requests and sensor state into safe track and arm commands.

    Call order: construct; feed ``drive``/``arms``/``estop``/``on_*`` as they happen; call
    ``tick`` at >= 50 Hz (and after each request) and write its result to the PLC.
    """

    def __init__(
        self,
        config: SafetyConfig,
        clock: Callable[[], int],
        listener: SafetyListener | None = None,
        required_devices: Iterable[str] = REQUIRED_DEVICES,
    ) -> None:
        config.check()
        self._cfg = config
        self._clock = clock
        self._listener = listener
        self._target = MotionTarget()
        self._out = MotionTarget()
        self._guards = GuardFlags(faults=set(required_devices))
        self._estop = False
        self._estop_reason: str | None = None
        self._stair_mode = False
        self._armed = False
        self._last_seq: int | None = None
        self._last_msg_ns: int | None = None  # any accepted request of the holder
        self._deadman_held = False
        self._drive_press_ns = 0
        self._arm_held = False
        self._arm_press_ns = 0
        self._arms = ArmState()
        self._attitude_ns: int | None = None
        self._pitch_roll = (math.nan, math.nan)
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

        A request without the deadman is the release: a zero target, and it re-arms motion
        after a trip. Every accepted request counts as fresh for the heartbeat.
        """
        if not holder_ok:
            return "not the control lease holder"
        if self._last_seq is not None and seq <= self._last_seq:
            return f"stale sequence number {seq} (last {self._last_seq})"
        now = self._clock()
        self._last_seq = seq
        self._fresh(now, user)
        if not deadman:
            self._deadman_held = False
            self._target = MotionTarget()
            if not self._cfg.ramp_release:
                self._out = MotionTarget()
            self._release(user)
            return None
        self._deadman_held = True
        self._drive_press_ns = now
        self._update_attitude(now)
        refusal = self._motion_refusal()
        if refusal is not None:
            self._target = MotionTarget()
            return refusal
        lin_limit, ang_limit = self._speed_limits()
        self._target = MotionTarget(clamp_speed(linear_mps, lin_limit), clamp_speed(angular_radps, ang_limit))
        return None

    def arms(
        self,
        holder_ok: bool,
        front_target_rad: float | None,
        rear_target_rad: float | None,
        front_jog: int,
        rear_jog: int,
        user: str,
    ) -> str | None:
        """Offer an arm request (hold-to-run: repeat it within ``watchdog_s`` while held).

        One with neither target nor jog is the arms' release (it re-arms like a drive
        release). Returns None if accepted, else the refusal reason; a refused press holds
        the arms.
        """
        if not holder_ok:
            return "not the control lease holder"
        for name, jog in (("front_jog", front_jog), ("rear_jog", rear_jog)):
            if jog not in (-1, 0, 1):
                return f"{name}: expected -1, 0 or 1, got {jog!r}"
        lo, hi = self._cfg.arm_min_rad, self._cfg.arm_max_rad
        for name, target in (("front_target_rad", front_target_rad), ("rear_target_rad", rear_target_rad)):
            reason = check_target(name, target, lo, hi)
            if reason is not None:
                return reason
        now = self._clock()
        self._fresh(now, user)
        if front_target_rad is None and rear_target_rad is None and front_jog == 0 and rear_jog == 0:
            self._arm_held = False
            self._arm_hold()
            self._release(user)
            return None
        self._arm_held = True
        self._arm_press_ns = now
        self._update_attitude(now)
        refusal = self._motion_refusal("arm motion")
        if refusal is None and self._guards.attitude_lost:
            refusal = "arm motion refused: attitude unknown (compass lost)"
        intent = ArmIntent(front_target_rad, rear_target_rad, front_jog, rear_jog)
        if refusal is None and not self._tip_margin_ok(intent):
            refusal = "arm motion refused: tilted past the warning limit; only moves toward flat are allowed"
        if refusal is not None:
            self._arm_hold()
            return refusal
        self._arms.intent = intent
        return None

    def estop(self, user: str | None, reason: str) -> None:
        """Latch the e-stop (any client may). Stops tracks and arms at once."""
        if not self._estop:
            self._estop = True
            self._estop_reason = reason
            self._emit("estop", f"e-stop pressed: {reason}", user)
        self._trip()

    def reset_estop(self, user: str, role: str) -> str | None:
        """Reset a latched e-stop. Operators only; never restarts motion."""
        if role != "operator":
            return "only an operator may reset the e-stop"
        if not self._estop:
            return "e-stop is not latched"
        self._estop = False
        self._estop_reason = None
        self._trip()
        self._emit("estop_reset", "e-stop reset; release the deadman before driving", user)
        return None

    def on_operator_lost(self, user: str) -> None:
        """The lease holder's socket closed or its tab was hidden: stop now."""
        self.on_lease_change()
        self._emit("operator_lost", f"operator {user} lost: tracks and arms stopped", user)

    def on_lease_change(self) -> None:
        """The lease was taken, handed over or given up: stop, and start the sequence again."""
        self._trip()
        self._last_seq = None
        self._last_msg_ns = None

    # ----------------------------------------------------------------- output
    def tick(self) -> TrackCommand:
        """Advance the ramp and the watchdog; return what to send to the PLC now."""
        now = self._clock()
        dt_s = 0.0 if self._last_tick_ns is None else max(0.0, (now - self._last_tick_ns) / NS_PER_S)
        self._last_tick_ns = now
        wd = self._watchdog_ns()
        fresh = self._last_msg_ns is not None and now - self._last_msg_ns <= wd
        stale_press = (self._deadman_held and now - self._drive_press_ns > wd) or (
            self._arm_held and now - self._arm_press_ns > wd
        )
        if stale_press:
            moving = self._out.linear_mps != 0.0 or self._out.angular_radps != 0.0 or self._arm_moving()
            self._trip()
            if not self._watchdog_tripped:
                self._watchdog_tripped = True
                what = "tracks and arms stopped" + (", heartbeat stopped" if not fresh else "")
                self._emit(
                    "watchdog",
                    f"no fresh command while the deadman was held{'' if moving else ' (idle)'}: {what}",
                )
        if not fresh:
            self._target = MotionTarget()
            self._out = MotionTarget()
        self._update_attitude(now)
        if self._estop or self._blocking_reasons():
            self._stop_now()
        lin_limit, ang_limit = self._speed_limits()
        self._target = MotionTarget(
            clamp_speed(self._target.linear_mps, lin_limit),
            clamp_speed(self._target.angular_radps, ang_limit),
        )
        self._apply_guards_to_target()
        cfg = self._cfg
        self._out = MotionTarget(
            self._ramp(
                self._out.linear_mps,
                self._target.linear_mps,
                cfg.max_linear_accel_mps2,
                cfg.max_linear_decel_mps2,
                dt_s,
            ),
            self._ramp(
                self._out.angular_radps,
                self._target.angular_radps,
                cfg.max_angular_accel_radps2,
                cfg.max_angular_decel_radps2,
                dt_s,
            ),
        )
        half = cfg.tread_m / 2.0
        left = self._out.linear_mps - self._out.angular_radps * half
        right = self._out.linear_mps + self._out.angular_radps * half
        return TrackCommand(
            left,
            right,
            heartbeat=fresh and not self._estop,
            enabled=not self._estop,
            arms=self._arm_command(),
        )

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
        if self._guards.attitude_lost:
            reasons.append(
                "attitude unknown (compass lost): speed limited to "
                f"{self._cfg.attitude_lost_max_linear_mps:.2f} m/s, no stair mode or arm motion"
            )
        lin_limit, ang_limit = self._speed_limits()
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
            max_linear_mps=lin_limit,
            max_angular_radps=ang_limit,
            attitude_ok=not self._guards.attitude_lost,
            arms_moving=self._arm_moving(),
        )

    @property
    def config(self) -> SafetyConfig:
        """The limits in force."""
        return self._cfg

    # ---------------------------------------------------------------- helpers
    def _watchdog_ns(self) -> int:
        return int(self._cfg.watchdog_s * NS_PER_S)

    def _fresh(self, now: int, user: str) -> None:
        self._last_msg_ns = now
        if self._watchdog_tripped:
            self._watchdog_tripped = False
            self._emit("watchdog_clear", "fresh commands again", user)

    def _release(self, user: str) -> None:
        if not self._armed and not self._deadman_held and not self._arm_held:
            self._armed = True
            self._emit("armed", "motion re-armed: deadman released", user)

    def _motion_refusal(self, what: str = "motion") -> str | None:
        if self._estop:
            return "e-stop latched"
        blocked = self._blocking_reasons()
        if blocked:
            return f"{what} blocked: " + ", ".join(blocked)
        if not self._armed:
            return "release the deadman before driving again"
        return None

    def _arm_moving(self) -> bool:
        return self._arms.moving

    def _arm_command(self) -> ArmCommand:
        if self._arms.moving and not self._tip_margin_ok(self._arms.intent):
            self._arm_hold()  # e.g. a jog toward flat went through flat and now lifts the arm
        return self._arms.command()

    def _arm_hold(self) -> None:
        self._arms.hold()

    @staticmethod
    def _ramp(current: float, target: float, accel: float, decel: float, dt_s: float) -> float:
        if current == target:
            return target
        if current != 0.0 and (target * current <= 0.0 or abs(target) < abs(current)):
            # Slowing down (toward zero first when reversing): the deceleration limit.
            floor = target if target * current > 0.0 else 0.0
            step = decel * dt_s
            return max(floor, current - step) if current > 0.0 else min(floor, current + step)
        step = accel * (max(dt_s, START_STEP_S) if current == 0.0 else dt_s)
        return min(target, current + step) if target > current else max(target, current - step)

    def _stop_now(self) -> None:
        """A hard stop: zero at once, no ramp; the arms hold."""
        self._target = MotionTarget()
        self._out = MotionTarget()
        self._arm_hold()

    def _trip(self) -> None:
        """A hard stop that also needs a release before anything moves again."""
        self._stop_now()
        self._armed = False
        self._deadman_held = False
        self._arm_held = False

    def _emit(self, kind: str, message: str, user: str | None = None) -> None:
        if self._listener is not None:
            self._listener.on_safety_event(SafetyEvent(self._clock(), kind, message, user))
