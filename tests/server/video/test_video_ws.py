"""Video over the real server's /ws: per-camera wiring on the sim, the JPEG lane, refusals."""

from __future__ import annotations

import dataclasses
import io
import time
from pathlib import Path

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
