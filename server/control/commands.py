"""What each client message does: lease, drive, e-stop, arms, camera, map, recording, autonomy.

Called by ``RobotRuntime.handle`` on the event loop thread for every validated message.
Who may do what: anyone may e-stop, resume the map stream, report tab visibility and
watch the video (``Video*``, handed to ``server.video.service``);
operators may take the lease, reset the e-stop, save the map and record; only the lease
holder drives, moves the arms, switches cameras and stair mode, and starts autonomy
(``server.control.autonomy``, which sees every message first: teleop input pre-empts it).
A refusal is returned as a reason string, which the websocket answers with an ``Error``.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from server.stream import protocol as p

if TYPE_CHECKING:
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
) -> str | None:
    """One drive request to the safety supervisor, ticked and written to the PLC at once.

    The one way motion is requested: a teleop ``Drive`` and every autonomous request
    (``server.control.autonomy``) come through here. Returns the refusal reason or None.
    """
    reason = rt.safety.drive(holder, seq, deadman, linear_mps, angular_radps, user)
    rt.apply_tracks(rt.safety.tick())
    rt.publish_safety()
    return reason


def restart_drive_sequence(rt: RobotRuntime) -> None:
    """A hard stop that also restarts the supervisor's drive sequence (as a lease change
    does): used when the source of drive requests changes between teleop and autonomy."""
    rt.safety.on_lease_change()
    rt.apply_tracks(rt.safety.tick())
    rt.publish_safety()


def handle_command(rt: RobotRuntime, ch: ClientChannel, msg: p.ClientMessage) -> str | None:
    """Execute one validated client message for ``ch``; returns a refusal reason or None."""
    holder = rt.lease.holds(ch.id)
    operator = ch.role == "operator"
    auto = rt.autonomy
    if auto is not None and auto.observe(ch, msg):
        return None  # consumed (a Pong; the holder's idle release while autonomy drives)
    if isinstance(msg, p.Pong):
        return None
    if isinstance(msg, p.Drive):
        if not operator:
            return "viewers cannot drive"
        return drive_request(rt, holder, msg.seq, msg.deadman, msg.linear_mps, msg.angular_radps, ch.user)
    if isinstance(msg, p.EStop):
        rt.safety.estop(ch.user, msg.reason)
        rt.apply_tracks(rt.safety.tick())
        rt.publish_safety()
        return None
    if isinstance(msg, p.EStopReset):
        reason = rt.safety.reset_estop(ch.user, ch.role)
        rt.apply_tracks(rt.safety.tick())
        rt.publish_safety()
        return reason
    if isinstance(msg, p.Resume):
        ch.resume(rt.hub.stream.tiles_since(msg.map_version))
        return None
    if isinstance(msg, p.Visibility):
        if not msg.visible and holder:
            rt.safety.on_operator_lost(ch.user)
            rt.apply_tracks(rt.safety.tick())
            rt.publish_safety()
        return None
    if isinstance(msg, p.TakeLease):
        previous = rt.lease.holder_user
        reason = rt.lease.take(ch.id, ch.user, ch.role)
        if reason is None and not holder:
            # Motion never carries over: a new holder starts stopped and disarmed (release first).
            if previous is not None:
                rt.safety.on_operator_lost(previous)
            else:
                rt.safety.on_lease_change()
            rt.apply_tracks(rt.safety.tick())
            rt.publish_safety()
        rt.publish_lease()
        return reason
    if isinstance(msg, p.VideoOffer | p.VideoFallback | p.VideoAck | p.VideoStop):
        return _video_command(rt, ch, msg)  # viewers may watch
    if isinstance(msg, p.ReleaseLease):
        if holder:
            rt.lease.release(ch.id)
            rt.safety.on_operator_lost(ch.user)
            rt.apply_tracks(rt.safety.tick())
            rt.publish_lease()
        return None
    if not operator:
        return f"viewers cannot send {type(msg).__name__}"
    if isinstance(msg, AUTONOMY_TYPES):
        if auto is None:
            return "autonomy is not running on this server"
        return auto.command(ch, msg)
    if isinstance(msg, p.SaveMap):
        if rt.on_save_map is None:
            return "map saving is not configured"
        rt.on_save_map()
        return None
    if isinstance(msg, p.Recording):
        return rt.recording_action(msg.action)
    if not holder:
        return "take the control lease first"
    return _holder_command(rt, ch, msg)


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


def _holder_command(rt: RobotRuntime, ch: ClientChannel, msg: p.ClientMessage) -> str | None:
    if isinstance(msg, p.StairMode):
        reason = rt.safety.set_stair_mode(msg.on, ch.user)
        rt.publish_safety()
        return reason
    if isinstance(msg, p.Arms):
        # Arm motion is governed like track motion: the supervisor decides, hold-to-run.
        front, rear = msg.front_target_rad, msg.rear_target_rad
        if msg.preset is not None:
            front, rear = ARM_PRESETS[msg.preset]
        reason = rt.safety.arms(True, front, rear, msg.front_jog, msg.rear_jog, ch.user)
        rt.apply_tracks(rt.safety.tick())
        rt.publish_safety()
        return reason
    if rt.safety.state.estop:
        return "e-stop latched"
    if rt.plc is None:
        return "the PLC is not connected"
    if isinstance(msg, p.Camera):
        rt.plc.set_camera(msg.n)
        rt.show_camera(msg.n)
        return None
    return f"unsupported message {type(msg).__name__}"  # pragma: no cover - all types handled
