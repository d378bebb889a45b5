"""What each client message does: lease, drive, e-stop, arms, camera, map, recording, autonomy.

Called by ``RobotRuntime.handle`` on the main loop for every validated message; what moves
the robot (drive, arms, e-stop and its reset, stair mode, camera, and the stop on a lease
change or a hidden tab) is handed to the control thread with ``ControlLoop.submit``.
Who may do what: anyone may e-stop, resume the map stream, report tab visibility and
watch the video (``Video*``, handed to ``server.video.service``);
operators may take the lease, reset the e-stop, save the map and record; only the lease
holder drives, moves the arms, switches cameras and stair mode, sets the pose, and starts
autonomy (``server.control.autonomy``, which sees every message first: teleop input
pre-empts it). A refusal is returned as a reason string, which the websocket answers with
an ``Error``.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from mapping.types import Pose2D
from server.control.control_core import ControlCore
from server.stream import protocol as p

if TYPE_CHECKING:
    from server.control.control_loop import Reply
    from server.control.runtime import RobotRuntime
    from server.stream.hub import ClientChannel

#: Arm presets (front, rear) in radians: flat on the ground, raised to climb, lowered to descend.
ARM_PRESETS: dict[str, tuple[float, float]] = {
    "flat": (0.0, 0.0),
    "stairs_up": (math.radians(35.0), math.radians(-10.0)),
    "stairs_down": (math.radians(-20.0), math.radians(30.0)),
}


#: The autonomy messages (``server.control.autonomy``).
AUTONOMY_TYPES = (p.Goal, p.Waypoints, p.Explore, p.AutonomyControl)


def drive_request(
    rt: RobotRuntime,
    holder: bool,
    seq: int,
    deadman: bool,
    linear_mps: float,
    angular_radps: float,
    user: str,
    reply: Reply | None = None,
) -> None:
    """One drive request to the safety supervisor, ticked and written to the PLC on the
    control thread.

    The one way motion is requested: a teleop ``Drive`` and every autonomous request
    (``server.control.autonomy``) come through here. ``reply(reason)`` gets the refusal
    reason or None on the main loop once the control thread has run it.
    """
    rt.control.submit(lambda c: c.drive(holder, seq, deadman, linear_mps, angular_radps, user), reply)


def restart_drive_sequence(rt: RobotRuntime) -> None:
    """A hard stop that also restarts the supervisor's drive sequence (as a lease change
    does): used when the source of drive requests changes between teleop and autonomy."""
    rt.control.submit(lambda c: c.lease_change())


def handle_command(rt: RobotRuntime, ch: ClientChannel, msg: p.ClientMessage, reply: Reply) -> None:
    """Execute one validated client message for ``ch``; ``reply(reason)`` gets the refusal
    reason or None on the main loop. What moves the robot is handed to the control thread
    (``rt.control.submit``) and answered when it has run there; the rest runs here."""
    holder = rt.lease.holds(ch.id)
    operator = ch.role == "operator"
    control = rt.control
    user = ch.user
    auto = rt.autonomy
    if auto is not None and auto.observe(ch, msg):
        reply(None)  # consumed (a Pong; the holder's idle release while autonomy drives)
        return
    if isinstance(msg, p.Pong):
        reply(None)
        return
    if isinstance(msg, p.EStop):  # first: anyone may, and nothing is checked before it
        why = msg.reason
        control.submit(lambda c: c.estop(user, why), reply)
        return
    if isinstance(msg, p.Drive):
        if not operator:
            reply("viewers cannot drive")
            return
        drive_request(rt, holder, msg.seq, msg.deadman, msg.linear_mps, msg.angular_radps, user, reply)
        return
    if isinstance(msg, p.EStopReset):
        role = ch.role
        control.submit(lambda c: c.reset_estop(user, role), reply)
        return
    if isinstance(msg, p.Resume):
        ch.resume(rt.hub.stream.tiles_since(msg.map_version))
        reply(None)
        return
    if isinstance(msg, p.Visibility):
        if not msg.visible and holder:
            control.submit(lambda c: c.operator_lost(user), reply)
        else:
            reply(None)
        return
    if isinstance(msg, p.TakeLease):
        previous = rt.lease.holder_user
        reason = rt.lease.take(ch.id, ch.user, ch.role)
        if reason is None and not holder:
            # Motion never carries over: a new holder starts stopped and disarmed (release
            # first). Submitted before any command of the new holder, so it runs before them.
            if previous is not None:
                control.submit(lambda c: c.operator_lost(previous))
            else:
                control.submit(ControlCore.lease_change)
        rt.publish_lease()
        reply(reason)
        return
    if isinstance(msg, p.VideoOffer | p.VideoFallback | p.VideoAck | p.VideoStop):
        reply(_video_command(rt, ch, msg))  # viewers may watch
        return
    if isinstance(msg, p.ReleaseLease):
        if holder:
            rt.lease.release(ch.id)
            control.submit(lambda c: c.operator_lost(user))
            rt.publish_lease()
        reply(None)
        return
    if not operator:
        reply(f"viewers cannot send {type(msg).__name__}")
        return
    if isinstance(msg, AUTONOMY_TYPES):
        reply("autonomy is not running on this server" if auto is None else auto.command(ch, msg))
        return
    if isinstance(msg, p.SaveMap):
        if rt.on_save_map is None:
            reply("map saving is not configured")
            return
        rt.on_save_map()
        reply(None)
        return
    if isinstance(msg, p.Recording):
        reply(rt.recording_action(msg.action))
        return
    if not holder:
        if isinstance(msg, p.SetPose):
            reply("take the control lease first to set the pose")
            return
        reply("take the control lease first")
        return
    if isinstance(msg, p.SetPose):
        if auto is not None:
            auto.preempt("the pose was set")  # the mission's path was planned in the old frame
        reply(rt.localization.set_pose(Pose2D(msg.x_m, msg.y_m, msg.heading_rad), ch.user))
        return
    _holder_command(rt, ch, msg, reply)


def _video_command(
    rt: RobotRuntime, ch: ClientChannel, msg: p.VideoOffer | p.VideoFallback | p.VideoAck | p.VideoStop
) -> str | None:
    video = rt.video
    if isinstance(msg, p.VideoStop):
        if video is not None:
            video.stop_client(ch.id)
        return None
    if video is None:
        return "no video on this server"
    if isinstance(msg, p.VideoFallback):
        video.set_fallback(ch, msg.on)
        return None
    if isinstance(msg, p.VideoAck):
        video.ack(ch.id, msg.seq)
        return None
    reason: str | None = video.offer(ch, msg.sdp)
    return reason


def _holder_command(rt: RobotRuntime, ch: ClientChannel, msg: p.ClientMessage, reply: Reply) -> None:
    control, user = rt.control, ch.user
    if isinstance(msg, p.StairMode):
        on = msg.on
        control.submit(lambda c: c.stair_mode(on, user), reply)
        return
    if isinstance(msg, p.Arms):
        # Arm motion is governed like track motion: the supervisor decides, hold-to-run.
        front, rear = msg.front_target_rad, msg.rear_target_rad
        if msg.preset is not None:
            front, rear = ARM_PRESETS[msg.preset]
        fj, rj = msg.front_jog, msg.rear_jog
        control.submit(lambda c: c.arms(True, front, rear, fj, rj, user), reply)
        return
    if isinstance(msg, p.Camera):
        n = msg.n

        def camera(c: ControlCore) -> str | None:
            reason = c.set_camera(n)
            if reason is None:
                c.to_main(rt.show_camera, n)
            return reason

        control.submit(camera, reply)
        return
    reply(f"unsupported message {type(msg).__name__}")  # pragma: no cover - all types handled
