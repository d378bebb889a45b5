"""The wire protocol: JSON envelopes, client validation, binary frames (golden bytes)."""

from __future__ import annotations

import contextlib
import json
import math
import struct
import zlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from server.stream import protocol as p
from server.stream import protocol_binary as pb

# ---------------------------------------------------------------- JSON, server -> client


def test_pose_envelope_golden() -> None:
    text = p.encode_json(p.Pose(x_m=1.5, y_m=-2.0, theta_rad=0.25, stamp_ns=42))
    assert text == '{"type":"Pose","x_m":1.5,"y_m":-2.0,"theta_rad":0.25,"stamp_ns":42}'


def test_nested_and_nan_fields() -> None:
    msg = p.Telemetry(
        stamp_ns=1,
        left_cmd_mps=0.1,
        right_cmd_mps=0.2,
        left_mps=float("nan"),
        right_mps=0.0,
        front_arm_rad=0.0,
        rear_arm_rad=0.0,
        ir=(p.IrDistance(0.0, None, "too_far"), p.IrDistance(1.0, 0.5, "in_range")),
        pitch_rad=0.0,
        roll_rad=0.0,
        pitch_limit_rad=0.3,
        roll_limit_rad=0.3,
        gps=p.GpsFix(48.1, 11.5, 1, 7),
        camera=2,
        stair_mode=False,
        tracks_enabled=True,
        heartbeat=True,
    )
    d = json.loads(p.encode_json(msg))
    assert d["type"] == "Telemetry"
    assert d["left_mps"] is None
    assert d["ir"][1] == {"bearing_rad": 1.0, "distance_m": 0.5, "status": "in_range"}
    assert d["gps"]["satellites"] == 7
    health = p.DeviceHealth({"laser": p.DeviceStatus("faulted", "pty gone", 0.0)})
    assert json.loads(p.encode_json(health))["devices"]["laser"]["link"] == "faulted"


def test_message_types_lists_every_server_message() -> None:
    json_types = {t.__name__ for t in p.ServerMessage.__args__}  # type: ignore[attr-defined]
    binary_types = {t.__name__ for t in pb.BinaryMessage.__args__}  # type: ignore[attr-defined]
    assert set(p.MESSAGE_TYPES) == json_types | binary_types
    assert len(p.MESSAGE_TYPES) == len(set(p.MESSAGE_TYPES))


# ---------------------------------------------------------------- JSON, client -> server


def test_parse_drive_golden() -> None:
    msg = p.parse_client('{"type":"Drive","seq":17,"deadman":true,"linear_mps":0.3,"angular_radps":0}')
    assert msg == p.Drive(seq=17, deadman=True, linear_mps=0.3, angular_radps=0.0)
    assert isinstance(msg, p.Drive) and isinstance(msg.angular_radps, float)
    assert p.client_to_dict(msg) == {
        "type": "Drive",
        "seq": 17,
        "deadman": True,
        "linear_mps": 0.3,
        "angular_radps": 0.0,
    }


def test_parse_optional_and_literal_fields() -> None:
    assert p.parse_client('{"type":"Arms","preset":"stairs_up"}') == p.Arms(preset="stairs_up")
    assert p.parse_client('{"type":"Arms","front_target_rad":null,"rear_jog":-1}') == p.Arms(rear_jog=-1)
    assert p.parse_client('{"type":"Camera","n":3}') == p.Camera(3)
    assert p.parse_client('{"type":"EStopReset"}') == p.EStopReset()
    assert p.parse_client(b'{"type":"Resume","map_version":5}') == p.Resume(5)


@pytest.mark.parametrize(
    ("text", "reason", "msg_type", "seq"),
    [
        ("not json", "not valid JSON", None, None),
        ("[1,2]", "JSON object", None, None),
        ('{"seq":1}', "'type'", None, None),
        ('{"type":"Fly","seq":3}', "unknown message type", "Fly", 3),
        (
            '{"type":"Drive","seq":1,"deadman":true,"linear_mps":0.1}',
            "missing field 'angular_radps'",
            "Drive",
            1,
        ),
        ('{"type":"Drive","seq":2,"deadman":1,"linear_mps":0,"angular_radps":0}', "deadman", "Drive", 2),
        (
            '{"type":"Drive","seq":2,"deadman":true,"linear_mps":true,"angular_radps":0}',
            "linear_mps",
            "Drive",
            2,
        ),
        (
            '{"type":"Drive","seq":2,"deadman":true,"linear_mps":1e999,"angular_radps":0}',
            "finite",
            "Drive",
            2,
        ),
        ('{"type":"Drive","seq":"x","deadman":true,"linear_mps":0,"angular_radps":0}', "seq", "Drive", None),
        ('{"type":"Camera","n":4}', "expected one of", "Camera", None),
        ('{"type":"Camera","n":true}', "expected one of", "Camera", None),
        ('{"type":"StairMode","on":true,"extra":1}', "unknown field", "StairMode", None),
        ('{"type":"Recording","action":"pause"}', "action", "Recording", None),
        ('{"type":"EStop","reason":"' + "x" * 300 + '"}', "longer than", "EStop", None),
    ],
)
def test_parse_refuses_with_reason(text: str, reason: str, msg_type: str | None, seq: int | None) -> None:
    with pytest.raises(p.ClientMessageError) as info:
        p.parse_client(text)
    assert reason in info.value.reason
    assert info.value.msg_type == msg_type
    assert info.value.seq == seq


def test_parse_refuses_oversized() -> None:
    text = '{"type":"EStop","reason":"' + " " * p.MAX_CLIENT_MESSAGE_BYTES + '"}'
    with pytest.raises(p.ClientMessageError, match="exceeds"):
        p.parse_client(text)


@given(st.binary(max_size=300) | st.text(max_size=300))
def test_parse_random_input_only_raises_protocol_error(data: bytes | str) -> None:
    try:
        p.parse_client(data)
    except p.ClientMessageError as exc:
        assert exc.reason


@given(
    st.integers(0, 2**53),
    st.booleans(),
    st.floats(allow_nan=False, allow_infinity=False, width=64),
    st.floats(allow_nan=False, allow_infinity=False, width=64),
)
def test_drive_round_trip(seq: int, deadman: bool, lin: float, ang: float) -> None:
    msg = p.Drive(seq, deadman, lin, ang)
    assert p.parse_client(json.dumps(p.client_to_dict(msg))) == msg


# ---------------------------------------------------------------- binary frames

SNAPSHOT_HEAD = bytes.fromhex(
    "01"
    "01"
    "0000"  # kind 1, format 1, reserved
    "0700000000000000"  # map_version 7
    "000000000000f8bf"  # origin_x_m -1.5
    "0000000000000040"  # origin_y_m 2.0
    "9a9999999999a93f"  # resolution_m 0.05
    "02000000"
    "02000000"  # width 2, height 2
)
TILES_HEAD = bytes.fromhex(
    "02"
    "01"
    "0000"
    "0900000000000000"  # map_version 9
    "0000000000000000"
    "0000000000000000"  # origin 0, 0
    "9a9999999999b93f"  # resolution 0.1
    "80000000"
    "40000000"  # width 128, height 64
    "01000000"  # one tile
    "0100"
    "0000"
    "40000000"
    "00000000"
    "0200"
    "0100"  # tile (1,0) at col 64 row 0, 2x1
)
SCAN_FRAME = bytes.fromhex(
    "03"
    "01"
    "0000"
    "7b00000000000000"  # stamp_ns 123
    "000000000000f03f"
    "00000000000000c0"
    "000000000000e03f"  # pose 1.0, -2.0, 0.5
    "02000000"  # two points
    "0000803f"
    "00000000"
    "00000000"
    "00000040"  # (1, 0), (0, 2)
)


def test_snapshot_golden_both_directions() -> None:
    cells = bytes([0xFF, 0, 100, 50])
    msg = pb.MapSnapshot(7, -1.5, 2.0, 0.05, 2, 2, cells)
    frame = pb.encode(msg)
    assert frame[: len(SNAPSHOT_HEAD)] == SNAPSHOT_HEAD
    assert zlib.decompress(frame[len(SNAPSHOT_HEAD) :]) == cells
    assert pb.decode(SNAPSHOT_HEAD + zlib.compress(cells)) == msg
    grid = pb.cells_array(cells, 2, 2)
    assert grid[0, 0] == -1 and grid[1, 0] == 100


def test_tiles_golden_both_directions() -> None:
    tile = pb.Tile(1, 0, 64, 0, 2, 1, bytes([0, 100]))
    msg = pb.MapTiles(9, 0.0, 0.0, 0.1, 128, 64, (tile,))
    frame = pb.encode(msg)
    nbytes = struct.unpack_from("<I", frame, len(TILES_HEAD))[0]
    assert frame[: len(TILES_HEAD)] == TILES_HEAD
    assert zlib.decompress(frame[len(TILES_HEAD) + 4 :]) == bytes([0, 100])
    assert len(frame) == len(TILES_HEAD) + 4 + nbytes
    z = zlib.compress(bytes([0, 100]))
    assert pb.decode(TILES_HEAD + struct.pack("<I", len(z)) + z) == msg


def test_scan_golden_both_directions() -> None:
    msg = pb.scan_from_points(123, (1.0, -2.0, 0.5), np.array([[1.0, 0.0], [0.0, 2.0]]))
    assert pb.encode(msg) == SCAN_FRAME
    assert pb.decode(SCAN_FRAME) == msg
    assert msg.count == 2
    assert len(SCAN_FRAME) - 8 * msg.count == 40  # points start 4-byte aligned


@pytest.mark.parametrize(
    ("frame", "match"),
    [
        (b"\x01", "shorter"),
        (b"\x09\x01\x00\x00", "unknown binary frame kind"),
        (b"\x01\x02\x00\x00", "unknown binary format"),
        (SNAPSHOT_HEAD[:20], "truncated"),
        (SNAPSHOT_HEAD + zlib.compress(b"\x00" * 5), "expected 4"),
        (SNAPSHOT_HEAD + b"garbage", "bad zlib"),
        (SCAN_FRAME[:-1], "does not match"),
        (TILES_HEAD + b"\xff\xff\x00\x00", "truncated tile data"),
    ],
)
def test_decode_refuses_bad_frames(frame: bytes, match: str) -> None:
    with pytest.raises(pb.BinaryFrameError, match=match):
        pb.decode(frame)


def test_decode_refuses_oversized_snapshot_without_inflating() -> None:
    head = bytearray(SNAPSHOT_HEAD)
    struct.pack_into("<II", head, 36, 100_000, 100_000)
    bomb = zlib.compress(b"\x00" * 1_000_000)
    with pytest.raises(pb.BinaryFrameError, match="exceeds"):
        pb.decode(bytes(head) + bomb)


@settings(max_examples=40)
@given(
    st.integers(1, 40),
    st.integers(1, 40),
    st.integers(0, 2**62),
    st.floats(-1e3, 1e3),
    st.floats(0.001, 1.0),
    st.data(),
)
def test_snapshot_round_trip(w: int, h: int, ver: int, ox: float, res: float, data: st.DataObject) -> None:
    cells = bytes(data.draw(st.lists(st.sampled_from([0xFF, 0, 50, 100]), min_size=w * h, max_size=w * h)))
    msg = pb.MapSnapshot(ver, ox, -ox, res, w, h, cells)
    assert pb.decode(pb.encode(msg)) == msg


@given(st.binary(max_size=200))
def test_decode_random_only_raises_frame_error(data: bytes) -> None:
    with contextlib.suppress(pb.BinaryFrameError):
        pb.decode(data)


def test_scan_points_are_float32() -> None:
    msg = pb.scan_from_points(0, (0.0, 0.0, math.pi), np.array([[0.1, 0.2]]))
    assert np.frombuffer(msg.points_xy, "<f4").tolist() == pytest.approx([0.1, 0.2])


def test_deep_nesting_is_a_protocol_error_not_a_recursion_error() -> None:
    with pytest.raises(p.ClientMessageError, match="nested deeper"):
        p.parse_client("[" * 2000 + "]" * 2000)
    with pytest.raises(p.ClientMessageError, match="nested deeper"):
        p.parse_client('{"a":' * 1000 + "1" + "}" * 1000, max_bytes=8192)


def test_brackets_inside_strings_do_not_count_as_nesting() -> None:
    msg = p.parse_client(json.dumps({"type": "EStop", "reason": '[[[[[[[[[[[[{{{{{{{{\\"[[['}))
    assert isinstance(msg, p.EStop)


@pytest.mark.parametrize("field", ["front_target_rad", "rear_target_rad"])
@pytest.mark.parametrize("value", [4.0, -3.2, 1e300])
def test_arm_targets_out_of_range_are_refused(field: str, value: float) -> None:
    with pytest.raises(p.ClientMessageError, match=f"{field}: must be within") as info:
        p.parse_client(json.dumps({"type": "Arms", field: value}))
    assert info.value.msg_type == "Arms"
    ok = p.parse_client(json.dumps({"type": "Arms", field: 3.14}))
    assert isinstance(ok, p.Arms) and getattr(ok, field) == 3.14


# ---------------------------------------------------------------- video


def test_video_offer_may_carry_a_long_sdp_but_nothing_else_may() -> None:
    sdp = "v=0\r\n" + "a=x\r\n" * 3000  # ~15 kB: a browser offer with every codec
    msg = p.parse_client(json.dumps({"type": "VideoOffer", "sdp": sdp}))
    assert msg == p.VideoOffer(sdp)
    with pytest.raises(p.ClientMessageError, match="4096-byte limit") as exc:
        p.parse_client(json.dumps({"type": "EStop", "reason": "x" * 5000}))
    assert exc.value.msg_type == "EStop"
    with pytest.raises(p.ClientMessageError, match="32768-byte limit"):
        p.parse_client(json.dumps({"type": "VideoOffer", "sdp": "x" * 40000}))
    with pytest.raises(p.ClientMessageError, match="sdp: expected a string"):
        p.parse_client(json.dumps({"type": "VideoOffer", "sdp": 5}))


def test_video_client_messages_validate() -> None:
    assert p.parse_client('{"type":"VideoFallback","on":true}') == p.VideoFallback(True)
    assert p.parse_client('{"type":"VideoStop"}') == p.VideoStop()
    with pytest.raises(p.ClientMessageError, match="expected a boolean"):
        p.parse_client('{"type":"VideoFallback","on":1}')
    assert p.parse_client('{"type":"VideoAck","seq":65535}') == p.VideoAck(65535)
    with pytest.raises(p.ClientMessageError, match=r"seq: must be within \[0, 65535\]"):
        p.parse_client('{"type":"VideoAck","seq":65536}')
    with pytest.raises(p.ClientMessageError, match="seq: expected an integer"):
        p.parse_client('{"type":"VideoAck","seq":1.5}')
    with pytest.raises(p.ClientMessageError, match="missing field 'seq'"):
        p.parse_client('{"type":"VideoAck"}')


def test_video_state_and_answer_envelopes_golden() -> None:
    assert p.encode_json(p.VideoAnswer("v=0")) == '{"type":"VideoAnswer","sdp":"v=0"}'
    text = p.encode_json(p.VideoState(2, "switched", "faulted", "gone", 0.0, 640, 480, True, 5.0))
    assert json.loads(text) == {
        "type": "VideoState",
        "camera": 2,
        "wiring": "switched",
        "link": "faulted",
        "last_error": "gone",
        "fps_hz": 0.0,
        "width": 640,
        "height": 480,
        "webrtc": True,
        "jpeg_fps": 5.0,
    }


def test_video_frame_golden_bytes_both_ways() -> None:
    frame = pb.VideoFrame(0x0102030405060708, 640, 480, 3, b"\xff\xd8JPEG", seq=0xABCD)
    data = pb.encode(frame)
    assert (
        data
        == bytes([4, 1, 0, 0])
        + struct.pack("<qHHBBH", 0x0102030405060708, 640, 480, 3, 0, 0xABCD)
        + b"\xff\xd8JPEG"
    )
    assert data[4:12] == bytes([8, 7, 6, 5, 4, 3, 2, 1])
    assert data[18:20] == bytes([0xCD, 0xAB])  # seq, little-endian
    assert pb.decode(data) == frame
    with pytest.raises(ValueError, match=r"seq must be 0\.\.65535"):
        pb.encode(pb.VideoFrame(0, 640, 480, 3, b"", seq=70000))
    with pytest.raises(pb.BinaryFrameError, match="truncated video frame"):
        pb.decode(data[:10])


@given(st.binary(max_size=64))
@settings(max_examples=100, deadline=None)
def test_video_frame_decoder_never_crashes_on_junk(junk: bytes) -> None:
    with contextlib.suppress(pb.BinaryFrameError):
        msg = pb.decode(bytes([4, 1, 0, 0]) + junk)
        assert isinstance(msg, pb.VideoFrame) and len(junk) >= 16


# ---------------------------------------------------------------- autonomy


def test_autonomy_client_messages_golden() -> None:
    text = (
        '{"type":"Waypoints","waypoints":[{"x_m":1,"y_m":2.5},{"x_m":-3,"y_m":0,"theta_rad":1.5}],"run":true}'
    )
    msg = p.parse_client(text)
    assert msg == p.Waypoints((p.Waypoint(1.0, 2.5), p.Waypoint(-3.0, 0.0, 1.5)), run=True)
    assert json.loads(json.dumps(p.client_to_dict(msg))) == {
        "type": "Waypoints",
        "waypoints": [
            {"x_m": 1.0, "y_m": 2.5, "theta_rad": None},
            {"x_m": -3.0, "y_m": 0.0, "theta_rad": 1.5},
        ],
        "run": True,
    }
    assert p.parse_client('{"type":"Goal","x_m":1,"y_m":2,"theta_rad":null}') == p.Goal(1.0, 2.0)
    assert p.parse_client('{"type":"Explore"}') == p.Explore(return_home=False)
    assert p.parse_client('{"type":"AutonomyControl","action":"pause"}') == p.AutonomyControl("pause")
    assert p.parse_client('{"type":"Pong","n":7}') == p.Pong(7)


@pytest.mark.parametrize(
    ("text", "reason"),
    [
        ('{"type":"Goal","x_m":1}', "missing field 'y_m'"),
        ('{"type":"Goal","x_m":1e9,"y_m":0}', "x_m: must be within"),
        ('{"type":"Goal","x_m":1,"y_m":0,"theta_rad":7}', "theta_rad: must be within"),
        ('{"type":"Goal","x_m":"1","y_m":0}', "x_m: expected a number"),
        ('{"type":"Waypoints","waypoints":{}}', "waypoints: expected an array"),
        ('{"type":"Waypoints","waypoints":[3]}', "waypoints[0]: expected an object"),
        ('{"type":"Waypoints","waypoints":[{"x_m":1}]}', "waypoints[0]: missing field 'y_m'"),
        ('{"type":"Waypoints","waypoints":[{"x_m":1,"y_m":0,"z":1}]}', "waypoints[0]: unknown field"),
        ('{"type":"Waypoints","waypoints":[{"x_m":1,"y_m":-2e4}]}', "waypoints[0].y_m: must be within"),
        ('{"type":"Waypoints","waypoints":[{"x_m":1,"y_m":null}]}', "waypoints[0].y_m"),
        ('{"type":"AutonomyControl","action":"stop"}', "action: expected one of"),
        ('{"type":"Explore","return_home":1}', "return_home: expected a boolean"),
        ('{"type":"Pong","n":1.5}', "n: expected an integer"),
    ],
)
def test_autonomy_messages_refused_with_reason(text: str, reason: str) -> None:
    with pytest.raises(p.ClientMessageError) as err:
        p.parse_client(text)
    assert reason in err.value.reason


def test_waypoint_list_is_bounded() -> None:
    wps = ",".join('{"x_m":1,"y_m":1}' for _ in range(p.MAX_WAYPOINTS + 1))
    with pytest.raises(p.ClientMessageError, match=f"at most {p.MAX_WAYPOINTS}"):
        p.parse_client('{"type":"Waypoints","waypoints":[' + wps + "]}")


def test_autonomy_state_envelope_golden() -> None:
    msg = p.AutonomyState(
        "blocked",
        "waypoints",
        p.Waypoint(1.0, 2.0, None),
        (p.Waypoint(1.0, 2.0),),
        0,
        ((0.0, 0.0), (1.0, 2.0)),
        2.236,
        0.25,
        "no path: goal in unknown space",
        "olga",
        0,
        "stop",
    )
    assert json.loads(p.encode_json(msg)) == {
        "type": "AutonomyState",
        "state": "blocked",
        "mode": "waypoints",
        "goal": {"x_m": 1.0, "y_m": 2.0, "theta_rad": None},
        "waypoints": [{"x_m": 1.0, "y_m": 2.0, "theta_rad": None}],
        "waypoint_index": 0,
        "path": [[0.0, 0.0], [1.0, 2.0]],
        "remaining_m": 2.236,
        "progress": 0.25,
        "reason": "no path: goal in unknown space",
        "owner": "olga",
        "goals_reached": 0,
        "link_behaviour": "stop",
        "ready": True,
    }
    assert json.loads(p.encode_json(p.LinkQuality(0.05, None, -56.0, True)))["wifi_dbm"] == -56.0
    assert p.encode_json(p.Ping(3)) == '{"type":"Ping","n":3}'
