"""Client -> server messages of the ``/ws`` protocol and their validation.

Part of the protocol defined in ``server.stream.protocol`` (which re-exports everything here);
documented in ``docs/websocket.md``. ``parse_client`` validates a text frame strictly:
unknown types, unknown or missing fields, wrong JSON types (``true`` is not a number, ``1``
is not a boolean), non-finite numbers, long strings and oversized frames all raise
``ClientMessageError`` with a reason the server sends back in an ``Error`` message.
"""

from __future__ import annotations

import dataclasses
import json
import math
import types
import typing
from dataclasses import dataclass
from typing import Annotated, Any, Literal, Union, get_args, get_origin

from server.errors import ClientMessageError

#: Largest client text frame accepted (bytes). The server also caps frames at the socket.
MAX_CLIENT_MESSAGE_BYTES = 4096
#: ... except for a WebRTC offer (a browser's SDP lists every codec it has).
MAX_SIGNALLING_BYTES = 32768
#: Deepest JSON nesting accepted (no message needs more than 2); checked before parsing.
MAX_JSON_DEPTH = 8
#: Arm targets the PLC registers carry (radians; the driver refuses anything beyond).
ARM_TARGET_LIMIT_RAD = math.pi
#: Goal and waypoint coordinates beyond this (m) are refused (no map is that large).
MAX_COORDINATE_M = 10_000.0


@dataclass(frozen=True, slots=True)
class MaxLen:
    """Field metadata: a string longer than the default limit is accepted up to ``n``."""

    n: int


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

    #: Within +-``ARM_TARGET_LIMIT_RAD``.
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


@dataclass(frozen=True, slots=True)
class VideoOffer:
    """Start watching over WebRTC: the browser's SDP offer (one ``recvonly`` video m-line;
    ICE candidates gathered into it). Answered by ``VideoAnswer``; anyone logged in may watch."""

    sdp: Annotated[str, MaxLen(MAX_SIGNALLING_BYTES)]


@dataclass(frozen=True, slots=True)
class VideoFallback:
    """Take (``on``) or leave the JPEG lane: frames over this websocket at a capped rate."""

    on: bool


@dataclass(frozen=True, slots=True)
class VideoAck:
    """The console drew JPEG-lane frame ``seq`` (the ``VideoFrame`` header's number): the
    lane's flow control and its delay measurement (``server.video.jpeg_lane``)."""

    seq: int  # 0..65535


@dataclass(frozen=True, slots=True)
class SetPose:
    """Set the robot's pose on the map (lease holder only; the "2D pose estimate" tool).

    T_world_robot in the map frame; the robot becomes localized and scans are mapped again
    from this pose. ``x_m``/``y_m`` within +-``MAX_COORDINATE_M`` (and inside the map),
    ``heading_rad`` within +-2 pi.
    """

    x_m: float
    y_m: float
    heading_rad: float


@dataclass(frozen=True, slots=True)
class VideoStop:
    """Stop this client's video (closes its WebRTC peer and leaves the JPEG lane)."""


#: Most waypoints a ``Waypoints`` list may hold.
MAX_WAYPOINTS = 64


@dataclass(frozen=True, slots=True)
class Waypoint:
    """A target pose in the map frame: position (m) and optional final heading (rad)."""

    x_m: float
    y_m: float
    theta_rad: float | None = None


@dataclass(frozen=True, slots=True)
class Goal:
    """Drive autonomously to one pose (lease holder only); replaces any running mission."""

    x_m: float
    y_m: float
    theta_rad: float | None = None


@dataclass(frozen=True, slots=True)
class Waypoints:
    """The waypoint list, whole (the console adds, reorders and deletes locally and sends the
    result; lease holder only). ``run`` starts it from its first entry; otherwise a running
    list carries on toward the entry at the same position."""

    waypoints: tuple[Waypoint, ...]
    run: bool = False


@dataclass(frozen=True, slots=True)
class Explore:
    """Frontier exploration until no reachable frontier is left (lease holder only)."""

    return_home: bool = False


@dataclass(frozen=True, slots=True)
class AutonomyControl:
    """Pause, resume or cancel the running mission (lease holder; anyone may cancel)."""

    action: Literal["pause", "resume", "cancel"]


@dataclass(frozen=True, slots=True)
class Pong:
    """The answer to a server ``Ping`` (echoes its ``n``): the link's round trip."""

    n: int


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
    | VideoOffer
    | VideoFallback
    | VideoAck
    | VideoStop
    | Goal
    | Waypoints
    | Explore
    | AutonomyControl
    | Pong
    | SetPose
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
        VideoOffer,
        VideoFallback,
        VideoAck,
        VideoStop,
        Goal,
        Waypoints,
        Explore,
        AutonomyControl,
        Pong,
        SetPose,
    )
}
#: Types that may exceed ``MAX_CLIENT_MESSAGE_BYTES`` (up to ``MAX_SIGNALLING_BYTES``).
LARGE_TYPES = frozenset({"VideoOffer"})

_MAX_STR = 200
_MAX_INT = 2**53  # what a JS number carries exactly


def _shown(value: Any, limit: int = 40) -> str:
    """``repr(value)`` cut to ``limit`` characters, for error messages."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _check_value(name: str, hint: Any, value: Any) -> Any:
    """Validate ``value`` against a field type hint; return it (ints widened to float)."""
    origin = get_origin(hint)
    if origin is Annotated:
        base, *meta = get_args(hint)
        limit = next((m.n for m in meta if isinstance(m, MaxLen)), _MAX_STR)
        if base is str and isinstance(value, str):
            if len(value) > limit:
                raise ClientMessageError(f"{name}: longer than {limit} characters")
            return value
        return _check_value(name, base, value)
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
            except ClientMessageError as exc:
                errors.append(exc.reason)
        raise ClientMessageError(errors[0] if errors else f"{name}: must not be null")
    if origin is Literal:
        allowed = get_args(hint)
        # bool is an int in Python: refuse true for 1
        if isinstance(value, bool) and not all(isinstance(a, bool) for a in allowed):
            raise ClientMessageError(f"{name}: expected one of {list(allowed)}, got {_shown(value)}")
        if value not in allowed:
            raise ClientMessageError(f"{name}: expected one of {list(allowed)}, got {_shown(value)}")
        return value
    if origin is tuple:
        return _check_list(name, get_args(hint)[0], value)
    if dataclasses.is_dataclass(hint) and isinstance(hint, type):
        return _check_object(name, hint, value)
    if hint is bool:
        if not isinstance(value, bool):
            raise ClientMessageError(f"{name}: expected a boolean, got {type(value).__name__}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ClientMessageError(f"{name}: expected an integer, got {type(value).__name__}")
        if not -_MAX_INT <= value <= _MAX_INT:
            raise ClientMessageError(f"{name}: integer out of range")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ClientMessageError(f"{name}: expected a number, got {type(value).__name__}")
        f = float(value)
        if not math.isfinite(f):
            raise ClientMessageError(f"{name}: must be finite")
        return f
    if hint is str:
        if not isinstance(value, str):
            raise ClientMessageError(f"{name}: expected a string, got {type(value).__name__}")
        if len(value) > _MAX_STR:
            raise ClientMessageError(f"{name}: longer than {_MAX_STR} characters")
        return value
    raise ClientMessageError(f"{name}: unsupported field type")  # pragma: no cover - schema bug


def _check_list(name: str, item: Any, value: Any) -> tuple[Any, ...]:
    if not isinstance(value, list):
        raise ClientMessageError(f"{name}: expected an array, got {type(value).__name__}")
    if len(value) > MAX_WAYPOINTS:
        raise ClientMessageError(f"{name}: at most {MAX_WAYPOINTS} entries, got {len(value)}")
    return tuple(_check_value(f"{name}[{i}]", item, v) for i, v in enumerate(value))


def _check_object(name: str, cls: type[Any], value: Any) -> Any:
    if not isinstance(value, dict):
        raise ClientMessageError(f"{name}: expected an object, got {type(value).__name__}")
    hints = typing.get_type_hints(cls, include_extras=True)
    extra = sorted(set(value) - set(hints))
    if extra:
        raise ClientMessageError(f"{name}: unknown field(s) {extra[:5]}")
    kwargs: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if f.name in value:
            v = kwargs[f.name] = _check_value(f"{name}.{f.name}", hints[f.name], value[f.name])
            bounds = _RANGES.get((cls.__name__, f.name))
            if bounds is not None and v is not None and not bounds[0] <= v <= bounds[1]:
                lo, hi = bounds
                raise ClientMessageError(f"{name}.{f.name}: must be within [{lo:.4g}, {hi:.4g}]")
        elif f.default is dataclasses.MISSING:
            raise ClientMessageError(f"{name}: missing field {f.name!r}")
    return cls(**kwargs)


#: Numeric ranges checked after the types: (message type, field) -> (low, high), inclusive.
_RANGES: dict[tuple[str, str], tuple[float, float]] = {
    ("Arms", "front_target_rad"): (-ARM_TARGET_LIMIT_RAD, ARM_TARGET_LIMIT_RAD),
    ("Arms", "rear_target_rad"): (-ARM_TARGET_LIMIT_RAD, ARM_TARGET_LIMIT_RAD),
    ("VideoAck", "seq"): (0, 65535),
    ("Goal", "x_m"): (-MAX_COORDINATE_M, MAX_COORDINATE_M),
    ("Goal", "y_m"): (-MAX_COORDINATE_M, MAX_COORDINATE_M),
    ("Goal", "theta_rad"): (-2 * math.pi, 2 * math.pi),
    ("Waypoint", "x_m"): (-MAX_COORDINATE_M, MAX_COORDINATE_M),
    ("Waypoint", "y_m"): (-MAX_COORDINATE_M, MAX_COORDINATE_M),
    ("Waypoint", "theta_rad"): (-2 * math.pi, 2 * math.pi),
    ("SetPose", "x_m"): (-MAX_COORDINATE_M, MAX_COORDINATE_M),
    ("SetPose", "y_m"): (-MAX_COORDINATE_M, MAX_COORDINATE_M),
    ("SetPose", "heading_rad"): (-2 * math.pi, 2 * math.pi),
}


def _bound(v: float) -> str:
    return str(v) if isinstance(v, int) else f"{v:.4g}"


def json_depth(raw: bytes) -> int:
    """The deepest nesting of arrays and objects in a JSON text (brackets in strings skipped)."""
    if raw.count(b"[") + raw.count(b"{") <= 1:
        return raw.count(b"[") + raw.count(b"{")
    depth = deepest = 0
    in_str = escaped = False
    for byte in raw:
        if in_str:
            if escaped:
                escaped = False
            elif byte == 0x5C:  # backslash
                escaped = True
            elif byte == 0x22:  # quote
                in_str = False
        elif byte == 0x22:
            in_str = True
        elif byte in (0x5B, 0x7B):  # [ {
            depth += 1
            deepest = max(deepest, depth)
        elif byte in (0x5D, 0x7D):
            depth -= 1
    return deepest


_HINTS: dict[str, dict[str, Any]] = {
    name: typing.get_type_hints(cls, include_extras=True) for name, cls in CLIENT_TYPES.items()
}


def parse_client(text: str | bytes, max_bytes: int = MAX_CLIENT_MESSAGE_BYTES) -> ClientMessage:
    """Validate one client text frame and return its message.

    Raises:
        ClientMessageError: oversized, not JSON, not an object, unknown ``type``, unknown or
            missing fields, or a field of the wrong type or range. ``msg_type``/``seq`` are
            filled in when they could be read.
    """
    raw = text.encode() if isinstance(text, str) else text
    hard = max(max_bytes, MAX_SIGNALLING_BYTES)
    if len(raw) > hard:
        raise ClientMessageError(f"message of {len(raw)} bytes exceeds the {hard}-byte limit")
    if json_depth(raw) > MAX_JSON_DEPTH:
        raise ClientMessageError(f"JSON nested deeper than {MAX_JSON_DEPTH} levels")
    try:
        obj = json.loads(raw)
    except (ValueError, UnicodeDecodeError, RecursionError) as exc:
        raise ClientMessageError(f"not valid JSON: {exc}") from exc
    if not isinstance(obj, dict):
        raise ClientMessageError("a message must be a JSON object with a 'type' field")
    msg_type = obj.get("type")
    if not isinstance(msg_type, str):
        raise ClientMessageError("missing or non-string 'type' field")
    seq_raw = obj.get("seq")
    seq = seq_raw if isinstance(seq_raw, int) and not isinstance(seq_raw, bool) else None
    cls = CLIENT_TYPES.get(msg_type)
    if cls is None:
        shown = msg_type[:40]
        raise ClientMessageError(f"unknown message type {shown!r}", shown, seq)
    if len(raw) > max_bytes and msg_type not in LARGE_TYPES:
        raise ClientMessageError(
            f"message of {len(raw)} bytes exceeds the {max_bytes}-byte limit", msg_type, seq
        )
    hints = _HINTS[msg_type]
    kwargs: dict[str, Any] = {}
    extra = sorted(set(obj) - set(hints) - {"type"})
    if extra:
        raise ClientMessageError(f"unknown field(s) {extra[:5]}", msg_type, seq)
    for f in dataclasses.fields(cls):
        if f.name in obj:
            try:
                value = kwargs[f.name] = _check_value(f.name, hints[f.name], obj[f.name])
            except ClientMessageError as exc:
                raise ClientMessageError(exc.reason, msg_type, seq) from None
            bounds = _RANGES.get((msg_type, f.name))
            if bounds is not None and value is not None and not bounds[0] <= value <= bounds[1]:
                raise ClientMessageError(
                    f"{f.name}: must be within [{_bound(bounds[0])}, {_bound(bounds[1])}]", msg_type, seq
                )
        elif f.default is dataclasses.MISSING:
            raise ClientMessageError(f"missing field {f.name!r}", msg_type, seq)
    msg: ClientMessage = cls(**kwargs)
    return msg


def client_to_dict(msg: ClientMessage) -> dict[str, Any]:
    """The JSON envelope of a client message (used by tests and the benchmark client)."""
    out: dict[str, Any] = {"type": type(msg).__name__}
    out.update(dataclasses.asdict(msg))
    return out
