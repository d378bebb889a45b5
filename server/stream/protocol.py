"""The websocket wire protocol of ``/ws``, defined once (documented in ``docs/websocket.md``).

Text frames carry one JSON object ``{"type": <ClassName>, ...fields}``. Each message is a
frozen dataclass: server -> client ones below, client -> server ones in
``server.stream.protocol_client`` (re-exported here). ``encode_json`` serialises a server message
and ``parse_client`` validates a client message (unknown types, unknown or missing fields,
wrong JSON types, non-finite numbers and oversized frames all raise ``ClientMessageError``).

Binary frames carry the map and the laser scan (see ``server.stream.protocol_binary``): a 4-byte
common header ``kind u8, format u8, reserved u16`` then a kind-specific little-endian header.

Units: SI, radians, integer ns timestamps, REP-103 frames (x forward, y left, CCW positive).
Poses are T_world_robot in the map frame.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from typing import Any, Literal

from server.errors import ClientMessageError
from server.stream.protocol_client import (
    CLIENT_TYPES,
    MAX_CLIENT_MESSAGE_BYTES,
    MAX_WAYPOINTS,
    Arms,
    AutonomyControl,
    Camera,
    ClientMessage,
    Drive,
    EStop,
    EStopReset,
    Explore,
    Goal,
    Pong,
    Recording,
    ReleaseLease,
    Resume,
    SaveMap,
    SetPose,
    StairMode,
    TakeLease,
    VideoAck,
    VideoFallback,
    VideoOffer,
    VideoStop,
    Visibility,
    Waypoint,
    Waypoints,
    client_to_dict,
    parse_client,
)

#: Bump when a message changes incompatibly; sent in ``Hello``.
PROTOCOL_VERSION = 1


# --------------------------------------------------------------------------- server -> client


@dataclass(frozen=True, slots=True)
class Hello:
    """First message on every connection. ``session_id`` identifies this socket (lease holder id)."""

    user: str
    role: Literal["operator", "viewer"]
    session_id: str
    map_version: int
    protocol_version: int = PROTOCOL_VERSION
    #: Random per server start: a console that sees it change says "robot server restarted".
    server_id: str = ""


@dataclass(frozen=True, slots=True)
class LeaseState:
    """Who holds the control lease. ``holder_session`` is compared with ``Hello.session_id``."""

    holder_user: str | None
    holder_session: str | None


@dataclass(frozen=True, slots=True)
class Pose:
    """The robot pose T_world_robot in the map frame (>= 10 Hz)."""

    x_m: float
    y_m: float
    theta_rad: float
    stamp_ns: int


@dataclass(frozen=True, slots=True)
class IrDistance:
    """One infrared sensor: bearing in the robot frame, distance or None when out of range."""

    bearing_rad: float
    distance_m: float | None
    status: Literal["in_range", "too_near", "too_far", "unknown"]


@dataclass(frozen=True, slots=True)
class GpsFix:
    """A GPS fix (WGS84 degrees). ``fix_quality`` 0 = no fix (GGA convention)."""

    latitude_deg: float
    longitude_deg: float
    fix_quality: int
    satellites: int


@dataclass(frozen=True, slots=True)
class Telemetry:
    """Robot telemetry (>= 5 Hz). Track speeds: ``*_cmd_mps`` sent to the PLC, ``*_mps`` measured.

    ``plc_faults`` names the bits set in the PLC's fault word (``LEFT_MOTOR``, ``PLC4_LINK``...).
    """

    stamp_ns: int
    left_cmd_mps: float
    right_cmd_mps: float
    left_mps: float
    right_mps: float
    front_arm_rad: float
    rear_arm_rad: float
    ir: tuple[IrDistance, ...]
    pitch_rad: float
    roll_rad: float
    pitch_limit_rad: float
    roll_limit_rad: float
    gps: GpsFix | None
    camera: int
    stair_mode: bool
    tracks_enabled: bool
    heartbeat: bool
    plc_faults: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True)
class DeviceStatus:
    """Health of one device link (see ``drivers.state.DeviceState``)."""

    link: Literal["connecting", "connected", "faulted", "stopped"]
    last_error: str | None
    message_rate_hz: float


@dataclass(frozen=True, slots=True)
class DeviceHealth:
    """Every device's health, keyed by name (``laser``, ``compass``, ``plc``)."""

    devices: dict[str, DeviceStatus]


@dataclass(frozen=True, slots=True)
class SafetyState:
    """The safety supervisor's state. ``reasons``: why motion is currently stopped or limited."""

    estop: bool
    reasons: tuple[str, ...]
    stair_mode: bool
    max_linear_mps: float
    max_angular_radps: float
    watchdog_s: float
    ir_stop_distance_m: float
    pitch_limit_rad: float
    roll_limit_rad: float


@dataclass(frozen=True, slots=True)
class SafetyEvent:
    """One logged safety event (e-stop, watchdog, guard, take-over...). Never coalesced."""

    stamp_ns: int
    kind: str
    message: str
    user: str | None


@dataclass(frozen=True, slots=True)
class PastEvent:
    """A safety or operator event as the server's history keeps it (wall-clock time)."""

    wall_ns: int
    kind: str
    message: str
    user: str | None


@dataclass(frozen=True, slots=True)
class EventHistory:
    """Right after ``Hello``: the server's last events, oldest first (``server.stream.history``)."""

    events: tuple[PastEvent, ...]


@dataclass(frozen=True, slots=True)
class Error:
    """A refused client message: ``msg_type``/``seq`` name the offending message when known."""

    reason: str
    msg_type: str | None = None
    seq: int | None = None


@dataclass(frozen=True, slots=True)
class RecordingState:
    """Whether an MCAP recording is running and where it goes."""

    active: bool
    path: str | None


@dataclass(frozen=True, slots=True)
class MapInfo:
    """Geometry of the current map; sent on connect and whenever it changes (growth, upload)."""

    version: int
    width: int
    height: int
    resolution_m: float
    origin_x_m: float
    origin_y_m: float
    tile_size: int


@dataclass(frozen=True, slots=True)
class VideoAnswer:
    """The server's SDP answer to this client's ``VideoOffer`` (VP8, ICE candidates included)."""

    sdp: str


@dataclass(frozen=True, slots=True)
class VideoState:
    """The video as the server sees it (1 Hz and on change).

    ``camera``: the camera in the picture (as the PLC reports it); ``link``/``last_error``:
    the capture device's health (the ``video`` device in ``DeviceHealth``); ``fps_hz``:
    frames captured per second; ``webrtc``: False when the server refuses WebRTC (use the
    JPEG lane); ``jpeg_fps``: the JPEG lane's rate cap.
    """

    camera: int
    wiring: Literal["switched", "per_camera"]
    link: Literal["connecting", "connected", "faulted", "stopped"]
    last_error: str | None
    fps_hz: float
    width: int
    height: int
    webrtc: bool
    jpeg_fps: float


@dataclass(frozen=True, slots=True)
class AutonomyState:
    """Supervised autonomy as the server runs it (on connect, on change, 2 Hz while on).

    ``state``: ``idle``/``active``/``paused``/``blocked``/``succeeded``/``failed``/
    ``cancelled``; ``mode``: ``none``/``goal``/``waypoints``/``explore``/``return``/
    ``retreat``; ``reason``: why it is blocked, paused or ended ("no path: goal in unknown
    space", "IR guard: obstacle ahead", "pre-empted: teleop input"...); ``path``: the planned polyline still
    ahead, ``[[x_m, y_m], ...]`` (at most 200 points); ``progress``: 0..1 of the current
    leg's planned length driven; ``owner``: the user who started it.
    """

    state: str
    mode: str
    goal: Waypoint | None
    waypoints: tuple[Waypoint, ...]
    waypoint_index: int
    path: tuple[tuple[float, float], ...]
    remaining_m: float
    progress: float
    reason: str | None
    owner: str | None
    goals_reached: int
    link_behaviour: Literal["stop", "retreat"]
    #: False while the planner thread compiles its kernels (missions are refused until then).
    ready: bool = True


@dataclass(frozen=True, slots=True)
class ExploreProgress:
    """Explored (known-free) area against mission time (1 Hz while exploring, and once at the
    end; ``server.control.explore_progress``). ``samples``: ``[[t_s, area_m2], ...]`` since
    the exploration started, at most 120 (thinned evenly on long missions); ``active``:
    exploring now (false: the last exploration's curve, kept until the next)."""

    active: bool
    mission_s: float
    explored_m2: float | None
    samples: tuple[tuple[float, float], ...]


@dataclass(frozen=True, slots=True)
class Ping:
    """Link probe to the lease holder (``autonomy.ping_hz``); answer with ``Pong`` echoing ``n``."""

    n: int


@dataclass(frozen=True, slots=True)
class LinkQuality:
    """The operator link as the server measures it (1 Hz): round trip of the last ``Pong``,
    the gap since the holder's last message, Wi-Fi signal (dBm, null without
    ``/proc/net/wireless``) and whether the link counts as good."""

    rtt_s: float | None
    gap_s: float | None
    wifi_dbm: float | None
    good: bool


@dataclass(frozen=True, slots=True)
class PoseGuess:
    """A pose offered to the operator (T_world_robot, map frame)."""

    x_m: float
    y_m: float
    heading_rad: float


@dataclass(frozen=True, slots=True)
class Localization:
    """Whether the robot knows where it is on the map (on connect and on change).

    ``localized`` False (after a restart that continues the saved map, or a map upload):
    scans are streamed but not integrated into the map until the operator sends
    ``SetPose`` or the global search finds a unique pose. ``source``: who localized it
    (``start`` for a fresh map, ``operator``, ``search``). ``first_guess``: the pose saved
    with the autosave, tried first by the search. ``searching``: a search is running;
    ``last_score``/``last_uniqueness`` (0..1) and ``message``: the last attempt's outcome.
    """

    localized: bool
    source: Literal["start", "operator", "search"] | None
    first_guess: PoseGuess | None
    searching: bool
    attempts: int
    last_score: float | None
    last_uniqueness: float | None
    message: str


ServerMessage = (
    Hello
    | LeaseState
    | Pose
    | Telemetry
    | DeviceHealth
    | SafetyState
    | SafetyEvent
    | EventHistory
    | Error
    | RecordingState
    | MapInfo
    | VideoAnswer
    | VideoState
    | AutonomyState
    | ExploreProgress
    | Ping
    | LinkQuality
    | Localization
)

#: Every server -> client message type name: JSON ones here, binary ones decoded by the client
#: into an object with the same ``type`` name. ``web/`` must handle each (a test checks).
MESSAGE_TYPES: tuple[str, ...] = (
    "Hello",
    "LeaseState",
    "Pose",
    "Telemetry",
    "DeviceHealth",
    "SafetyState",
    "SafetyEvent",
    "EventHistory",
    "Error",
    "RecordingState",
    "MapInfo",
    "MapSnapshot",
    "MapTiles",
    "Scan",
    "VideoAnswer",
    "VideoState",
    "VideoFrame",
    "AutonomyState",
    "ExploreProgress",
    "Ping",
    "LinkQuality",
    "Localization",
)


def _plain(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, float) and not math.isfinite(value):
        return None  # JSON has no NaN; the console shows "unknown"
    return value


def to_dict(msg: ServerMessage) -> dict[str, Any]:
    """The JSON envelope of a server message: ``{"type": <ClassName>, ...fields}``."""
    out: dict[str, Any] = {"type": type(msg).__name__}
    out.update(_plain(msg))
    return out


def encode_json(msg: ServerMessage) -> str:
    """Serialise a server message to a text frame."""
    return json.dumps(to_dict(msg), separators=(",", ":"), allow_nan=False)


__all__ = [
    "CLIENT_TYPES",
    "MAX_CLIENT_MESSAGE_BYTES",
    "MAX_WAYPOINTS",
    "MESSAGE_TYPES",
    "PROTOCOL_VERSION",
    "Arms",
    "AutonomyControl",
    "AutonomyState",
    "Camera",
    "ClientMessage",
    "ClientMessageError",
    "DeviceHealth",
    "DeviceStatus",
    "Drive",
    "EStop",
    "EStopReset",
    "Error",
    "EventHistory",
    "Explore",
    "ExploreProgress",
    "Goal",
    "GpsFix",
    "Hello",
    "IrDistance",
    "LeaseState",
    "LinkQuality",
    "Localization",
    "MapInfo",
    "PastEvent",
    "Ping",
    "Pong",
    "Pose",
    "PoseGuess",
    "Recording",
    "RecordingState",
    "ReleaseLease",
    "Resume",
    "SafetyEvent",
    "SafetyState",
    "SaveMap",
    "ServerMessage",
    "SetPose",
    "StairMode",
    "TakeLease",
    "Telemetry",
    "VideoAck",
    "VideoAnswer",
    "VideoFallback",
    "VideoOffer",
    "VideoState",
    "VideoStop",
    "Visibility",
    "Waypoint",
    "Waypoints",
    "client_to_dict",
    "encode_json",
    "parse_client",
    "to_dict",
]
