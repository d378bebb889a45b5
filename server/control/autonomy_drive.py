"""The one way autonomous velocity requests reach the tracks.

:class:`DriveBridge` hands the navigator's request to the safety supervisor only as a
drive request of the lease holder through ``server.control.commands.drive_request`` (the
websocket teleop path's entry point), so lease, e-stop, clamp, ramp, watchdog, IR guard,
tip guard and device faults apply exactly as to teleop. Nothing here writes to the PLC.
:meth:`DriveBridge.end_motion` is the hard stop that restarts the supervisor's drive
sequence whenever the source of requests changes; the first request after it is a release,
so the supervisor arms for the new source.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

from mapping.planning.navigator import NavCommand
from server.control.autonomy_status import Owner
from server.control.commands import drive_request, restart_drive_sequence

if TYPE_CHECKING:
    from server.control.runtime import RobotRuntime


class DriveBridge:
    """Autonomous drive requests of the mission's owner to the supervisor (module docstring).
    All methods run on the event loop thread."""

    def __init__(self, runtime: RobotRuntime) -> None:
        self._rt = runtime
        self._engaged = False  # autonomous drive requests are going to the supervisor
        self._needs_release = True
        self._seq = 0
        self.requests = 0
        self.refusals = 0

    @property
    def engaged(self) -> bool:
        """Autonomous drive requests are going to the supervisor now."""
        return self._engaged

    def end_motion(self) -> None:
        """Hard stop of autonomous motion and a fresh drive sequence for the next source."""
        self._engaged = False
        self._needs_release = True
        restart_drive_sequence(self._rt)

    def drive(
        self, owner: Owner, cmd: NavCommand, on_result: Callable[[NavCommand, str | None], None]
    ) -> None:
        """One request for ``cmd``; ``on_result(cmd, refusal or None)`` on the loop once the
        control thread has run it."""
        rt = self._rt
        if self._needs_release:
            self._seq += 1
            drive_request(rt, rt.lease.holds(owner.client_id), self._seq, False, 0.0, 0.0, owner.user)
            self._needs_release = False
        self._engaged = True
        self.requests += 1
        self._seq += 1
        drive_request(
            rt,
            rt.lease.holds(owner.client_id),
            self._seq,
            cmd.driving,
            cmd.linear_mps,
            cmd.angular_radps,
            owner.user,
            lambda reason: on_result(cmd, reason),
        )

    def judge(self, cmd: NavCommand, reason: str | None) -> tuple[str | None, str | None]:
        """The supervisor's answer ``reason`` to the request for ``cmd``: ``(override,
        preempt)``, the reason to show instead of the navigator's (or None) and the reason
        to pre-empt the mission for (or None). Re-arms after the supervisor's own trip."""
        if reason is None:
            reasons = self._rt.safety_state.reasons
            if cmd.driving and cmd.linear_mps > 0 and "infrared: obstacle ahead" in reasons:
                return "IR guard: obstacle ahead", None
            if cmd.driving and cmd.linear_mps < 0 and "infrared: obstacle behind" in reasons:
                return "IR guard: obstacle behind", None
            return None, None
        self.refusals += 1
        if reason.startswith("not the control lease"):
            return None, "lease lost"
        if "e-stop" in reason:
            return None, "e-stop"
        if "release the deadman" in reason:
            self._needs_release = True  # after the supervisor's own trip (watchdog): re-arm
        return f"safety: {reason}", None
