"""The /ws endpoint under a real uvicorn with real websocket clients."""

from __future__ import annotations

import asyncio
import json
import socket

import pytest
from websockets.exceptions import InvalidStatus

from server.stream import protocol as p
from server.stream import protocol_binary as pb
from tests.server.harness import OPERATOR, VIEWER, Running, WsClient
from tests.util import MS


async def test_handshake_refused_without_session_or_with_foreign_origin(server: Running) -> None:
    with pytest.raises(InvalidStatus) as info:
        await server.ws(None)
    assert info.value.response.status_code == 403
    with pytest.raises(InvalidStatus) as info:
        await server.ws("forged-cookie")
    assert info.value.response.status_code == 403
    cookie = await server.login(OPERATOR)
    with pytest.raises(InvalidStatus) as info:
        await server.ws(cookie, origin="http://evil.example")
    assert info.value.response.status_code == 403
    ws = await server.ws(cookie)  # the same cookie from our own origin works
    hello = await ws.wait_type("Hello")
    assert hello["user"] == OPERATOR[0] and hello["role"] == "operator"
    await ws.close()


async def test_stream_on_connect_pose_telemetry_rates_and_map(server: Running) -> None:
    ws = await server.ws(await server.login(VIEWER))
    first = await ws.wait_type("Hello")
    assert ws.received[0][1] is first  # Hello comes first
    for t in ("LeaseState", "SafetyState", "DeviceHealth", "MapInfo", "MapSnapshot"):
        await ws.wait_type(t)
    snap = ws.last("MapSnapshot")["msg"]  # type: ignore[index]
    info = ws.last("MapInfo")
    assert info is not None and (snap.width, snap.height) == (info["width"], info["height"])
    assert len(snap.cells) == snap.width * snap.height
    # one second of streaming: pose >= 10 Hz, telemetry >= 5 Hz, scans and map deltas
    start = len(ws.received)
    await asyncio.sleep(1000 * MS)
    window = [m for _, m in ws.received[start:]]
    count = {t: sum(1 for m in window if m["type"] == t) for t in ("Pose", "Telemetry", "Scan", "MapTiles")}
    assert count["Pose"] >= 9, count
    assert count["Telemetry"] >= 4, count
    assert count["Scan"] >= 5, count
    tiles = [m["msg"] for m in window if m["type"] == "MapTiles"]
    assert tiles and all(t.width == snap.width for t in tiles)
    assert tiles[-1].map_version > snap.map_version
    assert all(len(t.cells) == t.w * t.h for frame in tiles for t in frame.tiles)
    telemetry = ws.last("Telemetry")
    assert telemetry is not None and len(telemetry["ir"]) == 8 and telemetry["camera"] == 1
    health = ws.last("DeviceHealth")
    assert health is not None and health["devices"]["laser"]["link"] == "connected"
    await ws.close()


async def test_snapshot_plus_deltas_rebuild_the_server_map(server: Running) -> None:
    ws = await server.ws(await server.login(VIEWER))
    snap = (await ws.wait_type("MapSnapshot"))["msg"]
    grid = bytearray(snap.cells)
    await ws.wait_for(lambda c: len(c.of("MapTiles")) >= 5, 5000, "5 tile frames")
    for m in ws.of("MapTiles"):
        for t in m["msg"].tiles:
            for r in range(t.h):
                row0 = (t.row0 + r) * snap.width + t.col0
                grid[row0 : row0 + t.w] = t.cells[r * t.w : (r + 1) * t.w]
    # Resume at the last version we hold: only tiles changed since arrive, then compare.
    version = ws.of("MapTiles")[-1]["msg"].map_version
    await ws.close()
    server.runtime.sim.drop_laser()  # freeze the map so the comparison is exact
    ws2 = await server.ws(await server.login(VIEWER))
    await ws2.send(p.client_to_dict(p.Resume(version)))
    frame = await ws2.wait_type("MapTiles", 3000)
    assert not ws2.of("MapSnapshot")
    for t in frame["msg"].tiles:
        for r in range(t.h):
            row0 = (t.row0 + r) * snap.width + t.col0
            grid[row0 : row0 + t.w] = t.cells[r * t.w : (r + 1) * t.w]
    assert bytes(grid) == server.runtime.hub.stream.occupancy().tobytes()
    await ws2.send(p.client_to_dict(p.Resume(0)))  # too old: a snapshot
    await ws2.wait_type("MapSnapshot", 3000)
    await ws2.close()


async def test_bad_messages_get_errors_and_other_clients_carry_on(server: Running) -> None:
    bad = await server.ws(await server.login(OPERATOR))
    good = await server.ws(await server.login(VIEWER))
    await bad.wait_type("Hello")
    await good.wait_type("Hello")
    cases = [
        "not json",
        json.dumps({"type": "Fly"}),
        json.dumps({"type": "Drive", "seq": 1, "deadman": "yes", "linear_mps": 0, "angular_radps": 0}),
        json.dumps({"type": "EStop", "reason": "x" * 5000}),  # over the 4 KiB message limit
    ]
    for text in cases:
        await bad.send(text)
    await bad.conn.send(b"\x00\x01")
    errors = await bad.wait_for(lambda c: len(c.of("Error")) >= 5 and c.of("Error"), 3000, "5 errors")
    reasons = [e["reason"] for e in errors]
    assert "not valid JSON" in reasons[0]
    assert errors[1]["msg_type"] == "Fly"
    assert "deadman" in reasons[2] and errors[2]["seq"] == 1
    assert "exceeds" in reasons[3]
    assert "binary" in reasons[4]
    # A frame over the socket limit closes only that connection.
    n_good = len(good.of("Pose"))
    await bad.send("x" * (70 * 1024))
    await asyncio.wait_for(bad.closed.wait(), 3000 * MS)
    await good.wait_for(lambda c: len(c.of("Pose")) > n_good + 5, 3000, "poses after the bad client")
    assert not good.closed.is_set() and not good.of("Error")
    await good.close()


async def test_twenty_viewers_at_once(server: Running) -> None:
    cookie = await server.login(VIEWER)
    clients = await asyncio.gather(*(server.ws(cookie) for _ in range(20)))
    try:
        await asyncio.gather(*(c.wait_type("MapSnapshot", 10000) for c in clients))
        marks = [len(c.received) for c in clients]
        await asyncio.gather(
            *(
                c.wait_for(lambda c, m=m: sum(1 for _, x in c.received[m:] if x["type"] == "Pose") >= 5, 5000)
                for c, m in zip(clients, marks, strict=True)
            )
        )
        assert len(server.runtime.hub.clients) == 20
    finally:
        await asyncio.gather(*(c.close() for c in clients))
    await asyncio.sleep(50 * MS)
    assert not server.runtime.hub.clients


async def test_slow_client_does_not_delay_others(server: Running) -> None:
    """A client that stops reading gets coalesced values; others and the mapper keep their rate."""
    sock = socket.socket()
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # a slow link: tiny window
    sock.connect(("127.0.0.1", server.port))
    slow = await server.ws(await server.login(VIEWER), max_queue=1, sock=sock)
    slow_id = (await slow.wait_type("Hello"))["session_id"]
    fast = await server.ws(await server.login(VIEWER))
    await fast.wait_type("MapSnapshot")
    slow._task.cancel()  # type: ignore[union-attr]  # stop reading: the TCP buffers fill up
    scans0 = server.runtime.scans_integrated
    mark = len(fast.received)
    await asyncio.sleep(2000 * MS)
    poses = [m for _, m in fast.received[mark:] if m["type"] == "Pose"]
    assert len(poses) >= 18
    assert server.runtime.scans_integrated - scans0 >= 15  # the mapper is not held up
    ch = server.runtime.hub.clients[slow_id]
    # what waits for the slow client stays bounded: one value per state topic
    assert len(ch._state) <= len(p.MESSAGE_TYPES) and len(ch._events) <= server.runtime.hub.max_events
    await fast.close()


def test_every_binary_kind_is_listed() -> None:
    assert {k.name for k in pb.FrameKind} == {"MAP_SNAPSHOT", "MAP_TILES", "SCAN", "VIDEO_FRAME"}
    assert {"MapSnapshot", "MapTiles", "Scan", "VideoFrame"} <= set(p.MESSAGE_TYPES)


_ = WsClient


async def test_repeated_drive_refusals_are_not_flooded(server: Running) -> None:
    viewer = await server.ws(await server.login(VIEWER))
    await viewer.wait_type("Hello")
    for seq in range(1, 11):  # 10 Hz of refused drives for half a second
        msg = p.Drive(seq, True, 0.2, 0.0)
        await viewer.send(p.client_to_dict(msg))
        await asyncio.sleep(50 * MS)
    await viewer.send({"type": "Camera", "n": 4})  # a different refusal still gets through
    await viewer.wait_for(lambda c: [e for e in c.of("Error") if e["msg_type"] == "Camera"], 2000)
    drives = [e for e in viewer.of("Error") if e["msg_type"] == "Drive"]
    assert len(drives) == 1 and drives[0]["seq"] == 1
    await viewer.close()
