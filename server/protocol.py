"""The websocket wire protocol of ``/ws``, defined once (documented in ``docs/websocket.md``).

Text frames carry one JSON object ``{"type": <ClassName>, ...fields}``. Each message is a
frozen dataclass below; ``encode_json`` serialises a server message and ``parse_client``
validates a client message (unknown types, unknown or missing fields, wrong JSON types,
non-finite numbers and oversized frames all raise ``ProtocolError`` with a reason).

Binary frames carry the map and the laser scan (see ``server.protocol_binary``): a 4-byte
common header ``kind u8, format u8, reserved u16`` then a kind-specific little-endian header.

Units: SI, radians, integer ns timestamps, REP-103 frames (x forward, y left, CCW positive).
Poses are T_world_robot in the map frame.
"""

from __future__ import annotations

import dataclasses
import json
import math
import types
import typing
from dataclasses import dataclass
from typing import Any, Literal, Union, get_args, get_origin

#: Bump when a message changes incompatibly; sent in ``Hello``.
PROTOCOL_VERSION = 1
#: Largest client text frame accepted (bytes). The server also caps frames at the socket.
MAX_CLIENT_MESSAGE_BYTES = 4096


class ProtocolError(Exception):
    """A client message that cannot be accepted.

    Attributes:
        reason: human-readable reason, sent back in an ``Error`` message.
        msg_type: the offending message's ``type`` if it could be read, else None.
        seq: the offending message's ``seq`` if it had a valid one, else None.
    """

    def __init__(self, reason: str, msg_type: str | None = None, seq: int | None = None) -> None:
        super().__init__(reason)
        self.reason = reason
        self.msg_type = msg_type
        self.seq = seq


# --------------------------------------------------------------------------- server -> client


@dataclass(frozen=True, slots=True)
class Hello:
    """First message on every connection. ``session_id`` identifies this socket (lease holder id)."""

    user: str
    role: Literal["operator", "viewer"]
    session_id: str
    map_version: int
    protocol_version: int = PROTOCOL_VERSION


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


ServerMessage = (
    Hello
    | LeaseState
    | Pose
    | Telemetry
    | DeviceHealth
    | SafetyState
    | SafetyEvent
    | Error
    | RecordingState
    | MapInfo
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
    "Error",
    "RecordingState",
    "MapInfo",
    "MapSnapshot",
    "MapTiles",
    "Scan",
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


# --------------------------------------------------------------------------- client -> server


@dataclass(frozen=True, slots=True)
class Drive:
    """Drive request (send at 10-20 Hz while held). ``deadman`` False means stop.

    ``seq`` must increase per connection; stale or repeated sequence numbers are refused.
    """

    seq: int
    deadman: bool
    linear_mps: float
    angular_radps: float


@dataclass(frozen=True, slots=True)
class Arms:
    """Track-arm command: targets (radians), jog (-1/0/1) or a preset; any combination."""

    front_target_rad: float | None = None
    rear_target_rad: float | None = None
    front_jog: Literal[-1, 0, 1] = 0
    rear_jog: Literal[-1, 0, 1] = 0
    preset: Literal["flat", "stairs_up", "stairs_down"] | None = None


@dataclass(frozen=True, slots=True)
class Camera:
    """Select the active camera (1..3)."""

    n: Literal[1, 2, 3]


@dataclass(frozen=True, slots=True)
class EStop:
    """Emergency stop: latches; any client may send it."""

    reason: str = "operator e-stop"


@dataclass(frozen=True, slots=True)
class EStopReset:
    """Clear the e-stop latch (operators only). Never restarts motion."""


@dataclass(frozen=True, slots=True)
class StairMode:
    """Stair mode raises the pitch limit (lease holder only)."""

    on: bool


@dataclass(frozen=True, slots=True)
class SaveMap:
    """Save the map to the state dir now (operators only)."""


@dataclass(frozen=True, slots=True)
class TakeLease:
    """Take the control lease (explicit take-over; operators only, logged)."""


@dataclass(frozen=True, slots=True)
class ReleaseLease:
    """Give the control lease back."""


@dataclass(frozen=True, slots=True)
class Resume:
    """After a reconnect: the map version the client holds; it gets the tiles changed since."""

    map_version: int


@dataclass(frozen=True, slots=True)
class Recording:
    """Start or stop the MCAP recording (operators only)."""

    action: Literal["start", "stop"]


@dataclass(frozen=True, slots=True)
class Visibility:
    """The console tab became hidden or visible; hidden counts as operator loss (tracks stop)."""

    visible: bool


ClientMessage = (
    Drive
    | Arms
    | Camera
    | EStop
    | EStopReset
    | StairMode
    | SaveMap
    | TakeLease
    | ReleaseLease
    | Resume
    | Recording
    | Visibility
)

CLIENT_TYPES: dict[str, type[Any]] = {
    cls.__name__: cls
    for cls in (
        Drive,
        Arms,
        Camera,
        EStop,
        EStopReset,
        StairMode,
        SaveMap,
        TakeLease,
        ReleaseLease,
        Resume,
        Recording,
        Visibility,
    )
}

_MAX_STR = 200
_MAX_INT = 2**53  # what a JS number carries exactly


def _check_value(name: str, hint: Any, value: Any) -> Any:
    """Validate ``value`` against a field type hint; return it (ints widened to float)."""
    origin = get_origin(hint)
    if origin is Union or origin is types.UnionType:
        options = get_args(hint)
        if value is None and type(None) in options:
            return None
        errors = []
        for opt in options:
            if opt is type(None):
                continue
            try:
                return _check_value(name, opt, value)
            except ProtocolError as exc:
                errors.append(exc.reason)
        raise ProtocolError(errors[0] if errors else f"{name}: must not be null")
    if origin is Literal:
        allowed = get_args(hint)
        # bool is an int in Python: refuse true for 1
        if isinstance(value, bool) and not all(isinstance(a, bool) for a in allowed):
            raise ProtocolError(f"{name}: expected one of {list(allowed)}, got {value!r}")
        if value not in allowed:
            raise ProtocolError(f"{name}: expected one of {list(allowed)}, got {value!r}")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ProtocolError(f"{name}: expected a boolean, got {type(value).__name__}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ProtocolError(f"{name}: expected an integer, got {type(value).__name__}")
        if not -_MAX_INT <= value <= _MAX_INT:
            raise ProtocolError(f"{name}: integer out of range")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ProtocolError(f"{name}: expected a number, got {type(value).__name__}")
        f = float(value)
        if not math.isfinite(f):
            raise ProtocolError(f"{name}: must be finite")
        return f
    if hint is str:
        if not isinstance(value, str):
            raise ProtocolError(f"{name}: expected a string, got {type(value).__name__}")
        if len(value) > _MAX_STR:
            raise ProtocolError(f"{name}: longer than {_MAX_STR} characters")
        return value
    raise ProtocolError(f"{name}: unsupported field type")  # pragma: no cover - schema bug


_HINTS: dict[str, dict[str, Any]] = {name: typing.get_type_hints(cls) for name, cls in CLIENT_TYPES.items()}


def parse_client(text: str | bytes, max_bytes: int = MAX_CLIENT_MESSAGE_BYTES) -> ClientMessage:
    """Validate one client text frame and return its message.

    Raises:
        ProtocolError: oversized, not JSON, not an object, unknown ``type``, unknown or
            missing fields, or a field of the wrong type or range. ``msg_type``/``seq`` are
            filled in when they could be read.
    """
    raw = text.encode() if isinstance(text, str) else text
    if len(raw) > max_bytes:
        raise ProtocolError(f"message of {len(raw)} bytes exceeds the {max_bytes}-byte limit")
    try:
        obj = json.loads(raw)
    except (ValueError, UnicodeDecodeError) as exc:
        raise ProtocolError(f"not valid JSON: {exc}") from exc
    if not isinstance(obj, dict):
        raise ProtocolError("a message must be a JSON object with a 'type' field")
    msg_type = obj.get("type")
    if not isinstance(msg_type, str):
        raise ProtocolError("missing or non-string 'type' field")
    seq_raw = obj.get("seq")
    seq = seq_raw if isinstance(seq_raw, int) and not isinstance(seq_raw, bool) else None
    cls = CLIENT_TYPES.get(msg_type)
    if cls is None:
        shown = msg_type[:40]
        raise ProtocolError(f"unknown message type {shown!r}", shown, seq)
    hints = _HINTS[msg_type]
    kwargs: dict[str, Any] = {}
    extra = sorted(set(obj) - set(hints) - {"type"})
    if extra:
        raise ProtocolError(f"unknown field(s) {extra[:5]}", msg_type, seq)
    for f in dataclasses.fields(cls):
        if f.name in obj:
            try:
                kwargs[f.name] = _check_value(f.name, hints[f.name], obj[f.name])
            except ProtocolError as exc:
                raise ProtocolError(exc.reason, msg_type, seq) from None
        elif f.default is dataclasses.MISSING:
            raise ProtocolError(f"missing field {f.name!r}", msg_type, seq)
    msg: ClientMessage = cls(**kwargs)
    return msg


def client_to_dict(msg: ClientMessage) -> dict[str, Any]:
    """The JSON envelope of a client message (used by tests and the benchmark client)."""
    out: dict[str, Any] = {"type": type(msg).__name__}
    out.update(_plain(msg))
    return out


__all__ = [
    "CLIENT_TYPES",
    "MAX_CLIENT_MESSAGE_BYTES",
    "MESSAGE_TYPES",
    "PROTOCOL_VERSION",
    "Arms",
    "Camera",
    "ClientMessage",
    "DeviceHealth",
    "DeviceStatus",
    "Drive",
    "EStop",
    "EStopReset",
    "Error",
    "GpsFix",
    "Hello",
    "IrDistance",
    "LeaseState",
    "MapInfo",
    "Pose",
    "ProtocolError",
    "Recording",
    "RecordingState",
    "ReleaseLease",
    "Resume",
    "SafetyEvent",
    "SafetyState",
    "SaveMap",
    "ServerMessage",
    "StairMode",
    "TakeLease",
    "Telemetry",
    "Visibility",
    "client_to_dict",
    "encode_json",
    "parse_client",
    "to_dict",
]
