"""The live Foxglove bridge: a real websocket client sees our topics and their messages."""

from __future__ import annotations

import asyncio
import json
import struct
from typing import Any

import numpy as np
import websockets

from mapping.types import Pose2D
from server.app_state import get_state
from server.sinks.foxglove_bridge import FoxgloveBridge
from tests.util import MS


class _Grid:
    resolution_m = 0.2
    origin_x_m = -1.0
    origin_y_m = -1.0
    width = 3
    height = 2

    def occupancy(self) -> np.ndarray:
        return np.array([[-1, 0, 100], [50, 50, 50]], dtype=np.int8)


async def _json_until(ws: Any, op: str) -> dict[str, Any]:
    while True:
        msg = await asyncio.wait_for(ws.recv(), 2000 * MS)
        if isinstance(msg, str):
            body = json.loads(msg)
            if body.get("op") == op:
                return dict(body)


async def _binary(ws: Any, publish: Any) -> bytes:
    """Publish until a binary message arrives (the subscription takes effect asynchronously)."""
    for _ in range(100):
        publish()
        try:
            msg = await asyncio.wait_for(ws.recv(), 50 * MS)
        except TimeoutError:
            continue
        if isinstance(msg, bytes):
            return msg
    raise AssertionError("no message for the subscription")


async def test_client_sees_topics_and_gets_pose_and_grid_messages() -> None:
    bridge = FoxgloveBridge(port=0)
    bridge.start()
    try:
        assert bridge.host == "127.0.0.1"
        assert bridge.port > 0
        async with websockets.connect(bridge.url, subprotocols=["foxglove.sdk.v1"]) as ws:  # type: ignore[list-item]
            info = await _json_until(ws, "serverInfo")
            assert info["name"] == "amr-console"
            advertised: dict[str, dict[str, Any]] = {}
            while set(advertised) < {"/laser/scan", "/pose", "/tf", "/map"}:
                for ch in (await _json_until(ws, "advertise"))["channels"]:
                    advertised[ch["topic"]] = ch
            assert advertised["/pose"]["schemaName"] == "foxglove.PoseInFrame"
            assert advertised["/map"]["schemaName"] == "foxglove.Grid"
            assert advertised["/laser/scan"]["schemaName"] == "foxglove.LaserScan"
            sub = {"id": 7, "channelId": advertised["/pose"]["id"]}
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [sub]}))
            frame = await _binary(ws, lambda: bridge.publish_pose(123_456_789, Pose2D(1.0, 2.0, 0.5)))
            opcode, sub_id, stamp = struct.unpack_from("<BIQ", frame)
            assert (opcode, sub_id, stamp) == (1, 7, 123_456_789)
            assert len(frame) > 13
            await ws.send(json.dumps({"op": "unsubscribe", "subscriptionIds": [7]}))
            sub = {"id": 8, "channelId": advertised["/map"]["id"]}
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [sub]}))
            frame = await _binary(ws, lambda: bridge.publish_grid(5_000_000_000, _Grid(), force=True))
            opcode, sub_id, stamp = struct.unpack_from("<BIQ", frame)
            assert (opcode, sub_id, stamp) == (1, 8, 5_000_000_000)
            assert bytes([0xFF, 0x00, 0x64, 0x32, 0x32, 0x32]) in frame[13:]  # the int8 cells
    finally:
        bridge.stop()
    assert not bridge.running
    bridge.publish_pose(1, Pose2D(0.0, 0.0, 0.0))  # after stop: ignored, no error


def test_grid_publishing_is_rate_limited() -> None:
    bridge = FoxgloveBridge(port=0, grid_period_s=1.0)
    assert not bridge.publish_grid(0, _Grid())  # not started
    bridge.start()
    try:
        assert bridge.publish_grid(1_000_000_000, _Grid())
        assert not bridge.publish_grid(1_900_000_000, _Grid())
        assert bridge.publish_grid(2_000_000_000, _Grid())
    finally:
        bridge.stop()


async def test_serve_streams_the_live_pose_and_map_to_foxglove(tmp_path: Any) -> None:
    from dataclasses import replace

    from server.settings import ServerSettings, Settings
    from tests.server.harness import running_server

    settings = Settings(server=replace(ServerSettings(), foxglove_port=0))
    async with running_server(tmp_path / "state", settings) as server:
        bridge = get_state(server.app).foxglove
        assert bridge.host == "127.0.0.1" and bridge.running
        async with websockets.connect(bridge.url, subprotocols=["foxglove.sdk.v1"]) as ws:  # type: ignore[list-item]
            advertised: dict[str, dict[str, Any]] = {}
            while set(advertised) < {"/laser/scan", "/pose", "/map"}:
                for ch in (await _json_until(ws, "advertise"))["channels"]:
                    advertised[ch["topic"]] = ch
            subs = [
                {"id": i, "channelId": advertised[t]["id"]} for i, t in enumerate(("/laser/scan", "/pose"))
            ]
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            seen: set[int] = set()
            for _ in range(200):  # the sim's scans (10 Hz) arrive without the test publishing
                msg = await asyncio.wait_for(ws.recv(), 3000 * MS)
                if isinstance(msg, bytes):
                    seen.add(struct.unpack_from("<BI", msg)[1])
                if seen == {0, 1}:
                    break
            assert seen == {0, 1}
