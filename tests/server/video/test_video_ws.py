"""Video over the real server's /ws: per-camera wiring on the sim, the JPEG lane, refusals."""

from __future__ import annotations

import dataclasses
import io
import time
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from server.settings import DeviceSettings, Settings, VideoSettings
from server.stream import protocol_binary as pb
from sim.camera import read_code
from tests.server.harness import OPERATOR, VIEWER, WsClient, running_server

WAIT_MS = 20_000


def frame_code(c: WsClient) -> tuple[int, int] | None:
    frames = c.of("VideoFrame")
    if not frames:
        return None
    msg = frames[-1]["msg"]
    assert isinstance(msg, pb.VideoFrame)
    img = np.asarray(Image.open(io.BytesIO(msg.jpeg)).convert("RGB"))
    return read_code(img, scale=msg.width / 640)


def protobuf_fields(data: bytes) -> dict[int, Any]:
    """The top-level fields of a protobuf message (varints as ints, length-delimited as bytes);
    enough to read a ``foxglove.CompressedImage`` back without its generated class."""
    out: dict[int, Any] = {}
    i = 0

    def varint() -> int:
        nonlocal i
        value = shift = 0
        while True:
            b = data[i]
            i += 1
            value |= (b & 0x7F) << shift
            shift += 7
            if not b & 0x80:
                return value

    while i < len(data):
        key = varint()
        field, wire = key >> 3, key & 7
        if wire == 0:
            out[field] = varint()
        elif wire == 2:
            n = varint()
            out[field] = data[i : i + n]
            i += n
        else:
            raise ValueError(f"wire type {wire} not expected in CompressedImage")
    return out


def read_topic(path: Path, topic: str) -> list[tuple[Any, Any, Any]]:
    """(schema, channel, message) of every message on ``topic`` of an MCAP file."""
    from mcap.reader import make_reader

    with path.open("rb") as f:
        return list(make_reader(f).iter_messages(topics=[topic]))


def settings(**video: object) -> Settings:
    return Settings(devices=DeviceSettings(video=dataclasses.replace(VideoSettings(), **video)))  # type: ignore[arg-type]


async def test_per_camera_wiring_switches_the_capture_device_and_writes_the_register(tmp_path: Path) -> None:
    async with running_server(tmp_path / "s", settings(wiring="per_camera", jpeg_fps=10.0)) as server:
        ws = await server.ws(await server.login(OPERATOR))
        ws.ack_video = True
        await ws.wait_type("Hello")
        await ws.send({"type": "VideoFallback", "on": True})
        await ws.wait_for(lambda c: (frame_code(c) or (0, 0))[1] == 1, WAIT_MS, "camera 1 on the JPEG lane")
        await ws.send({"type": "TakeLease"})
        await ws.wait_for(lambda c: (c.last("LeaseState") or {}).get("holder_user") == OPERATOR[0], WAIT_MS)
        await ws.send({"type": "Camera", "n": 2})
        await ws.wait_for(lambda c: (frame_code(c) or (0, 0))[1] == 2, WAIT_MS, "camera 2's own device")
        assert (await server.runtime.sim.plc_emulator.read_holding_commands()).camera == 2
        state = await ws.wait_for(
            lambda c: (c.last("VideoState") or {}).get("camera") == 2 and c.last("VideoState")
        )
        assert state["wiring"] == "per_camera"
        health = await ws.wait_for(
            lambda c: (c.last("DeviceHealth") or {}).get("devices", {}).get("video"), WAIT_MS, "video health"
        )
        assert health["link"] in ("connected", "connecting")
        await ws.close()


async def test_viewers_watch_but_cannot_switch_and_refusals_are_explained(tmp_path: Path) -> None:
    async with running_server(tmp_path / "s", settings(webrtc=False)) as server:
        ws = await server.ws(await server.login(VIEWER))
        ws.ack_video = True
        await ws.wait_type("Hello")
        await ws.send({"type": "VideoOffer", "sdp": "v=0\r\n"})
        err = await ws.wait_type("Error", WAIT_MS)
        assert err["msg_type"] == "VideoOffer" and "WebRTC is disabled" in err["reason"]
        await ws.send({"type": "VideoFallback", "on": True})
        await ws.wait_for(lambda c: frame_code(c) is not None, WAIT_MS, "a JPEG frame")
        await ws.send({"type": "Camera", "n": 3})
        refusal = await ws.wait_for(
            lambda c: next((m for m in c.of("Error") if m["msg_type"] == "Camera"), None), WAIT_MS
        )
        assert "viewers" in refusal["reason"]
        await ws.send({"type": "VideoStop"})
        await ws.close()


async def test_a_bad_offer_is_answered_with_an_error(tmp_path: Path) -> None:
    async with running_server(tmp_path / "s") as server:
        ws = await server.ws(await server.login(OPERATOR))
        await ws.wait_type("Hello")
        await ws.send({"type": "VideoOffer", "sdp": "not sdp at all"})
        err = await ws.wait_for(
            lambda c: next((m for m in c.of("Error") if m["msg_type"] == "VideoOffer"), None), WAIT_MS
        )
        assert "no video m-line" in err["reason"]
        await ws.close()


async def test_a_client_that_does_not_acknowledge_gets_the_window_not_a_queue(tmp_path: Path) -> None:
    async with running_server(tmp_path / "s", settings(jpeg_fps=10.0)) as server:
        ws = await server.ws(await server.login(VIEWER))  # acknowledges nothing
        await ws.wait_type("Hello")
        await ws.send({"type": "VideoFallback", "on": True})
        await ws.wait_for(lambda c: len(c.of("VideoFrame")) >= 3, WAIT_MS, "the window's three frames")
        acker = await server.ws(await server.login(OPERATOR))
        acker.ack_video = True
        await acker.wait_type("Hello")
        await acker.send({"type": "VideoFallback", "on": True})
        # The acknowledging console keeps getting frames meanwhile; the silent one only gets
        # a window's worth (3) per 2 s ack timeout, however long it stays.
        await acker.wait_for(lambda c: len(c.of("VideoFrame")) >= 20, WAIT_MS, "20 acknowledged frames")
        seqs = [m["msg"].seq for m in acker.of("VideoFrame")]
        assert seqs == list(range(1, len(seqs) + 1))
        first = next(t for t, m in ws.received if m["type"] == "VideoFrame")
        silent = len(ws.of("VideoFrame"))
        assert 3 <= silent <= 3 * (1 + (time.monotonic() - first) / 2.0)
        assert silent < len(seqs)
        await ws.close()
        await acker.close()


async def test_a_recording_holds_the_selected_camera_as_compressed_images(tmp_path: Path) -> None:
    async with running_server(tmp_path / "s", settings(wiring="per_camera")) as server:
        ws = await server.ws(await server.login(OPERATOR))
        await ws.wait_type("Hello")
        await ws.send({"type": "TakeLease"})
        await ws.wait_for(lambda c: (c.last("LeaseState") or {}).get("holder_user") == OPERATOR[0], WAIT_MS)
        await ws.send({"type": "Recording", "action": "start"})
        state = await ws.wait_for(lambda c: [s for s in c.of("RecordingState") if s["active"]], WAIT_MS)
        path = Path(state[0]["path"])
        video = server.runtime.video
        assert video is not None
        start = video.images_recorded
        await ws.wait_for(lambda _c: video.images_recorded >= start + 5, WAIT_MS, "camera 1 recorded")
        await ws.send({"type": "Camera", "n": 2})
        await ws.wait_for(lambda c: (c.last("VideoState") or {}).get("camera") == 2, WAIT_MS, "camera 2")
        switched = video.images_recorded
        await ws.wait_for(lambda _c: video.images_recorded >= switched + 10, WAIT_MS, "camera 2 recorded")
        await ws.send({"type": "Recording", "action": "stop"})
        await ws.wait_for(lambda c: not (c.last("RecordingState") or {"active": True})["active"], WAIT_MS)
        await ws.close()
    images = read_topic(path, "/camera/image")
    schema, channel = images[0][0], images[0][1]
    assert schema.name == "foxglove.CompressedImage" and channel.message_encoding == "protobuf"
    seen: dict[str, set[int]] = {}
    stamps = []
    for _s, _c, m in images:
        fields = protobuf_fields(m.data)
        assert fields[3] == b"jpeg"
        img = np.asarray(Image.open(io.BytesIO(fields[2])).convert("RGB"))
        assert img.shape == (480, 640, 3)  # the full picture, whatever the lanes send
        code = read_code(img)
        assert code is not None
        seen.setdefault(fields[4].decode(), set()).add(code[1])
        stamp = protobuf_fields(fields[1])  # google.protobuf.Timestamp: seconds (1), nanos (2)
        stamps.append(int(stamp.get(1, 0)) * 10**9 + int(stamp.get(2, 0)))
    # Each frame is labelled with the camera it shows (the frame code drawn by that mount);
    # a frame captured around the switch may still carry the old camera's label.
    assert {"camera1", "camera2"} <= set(seen)
    assert seen["camera2"] >= {2} and seen["camera1"] >= {1}
    assert stamps == sorted(stamps)
