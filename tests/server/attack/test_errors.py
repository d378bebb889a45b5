"""Errors stay errors: hostile but well-framed input gets an Error or a short 4xx, and the
connection, the lease and the map stay as they were."""

from __future__ import annotations

import io
import json
import zipfile

import numpy as np

from mapping import mapfiles
from mapping.grid import OccupancyGrid
from server.http.auth import COOKIE_NAME
from tests.server.attack.conftest import alive
from tests.server.control.test_teleop import release_when_ready
from tests.server.harness import OPERATOR, Running, WsClient


async def _holder(srv: Running) -> tuple[WsClient, str]:
    ws = await srv.ws(await srv.login(OPERATOR))
    hello = await ws.wait_type("Hello")
    await ws.send({"type": "TakeLease"})
    await ws.wait_for(
        lambda c: any(m.get("holder_session") == hello["session_id"] for m in c.of("LeaseState")), 3000
    )
    return ws, hello["session_id"]


async def test_deeply_nested_message_gets_an_error(server: Running) -> None:
    ws, sid = await _holder(server)
    await ws.send("[" * 2000 + "]" * 2000)
    err = await ws.wait_type("Error")
    assert "nested deeper" in err["reason"]
    assert not ws.closed.is_set() and server.runtime.lease.holder == sid


async def test_arm_target_beyond_the_registers_gets_an_error_and_keeps_the_lease(server: Running) -> None:
    ws, sid = await _holder(server)
    await ws.send({"type": "Arms", "front_target_rad": 4.0})
    err = await ws.wait_type("Error")
    assert err["msg_type"] == "Arms" and "front_target_rad" in err["reason"]
    assert not ws.closed.is_set() and server.runtime.lease.holder == sid
    await release_when_ready(ws)  # a new holder starts disarmed (docs/websocket.md)
    mark = len(ws.received)
    await ws.send({"type": "Arms", "front_target_rad": 1.0})
    await ws.wait_type("Pose", after=mark)
    assert not any(m["type"] == "Error" for _, m in ws.received[mark:])


def _zip(yaml_text: bytes, pgm: bytes) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("map.yaml", yaml_text)
        z.writestr("map.pgm", pgm)
    return buf.getvalue()


_PGM = mapfiles.encode_pgm(np.full((4, 4), 254, np.uint8))
_YAML = (
    b"image: map.pgm\nresolution: 0.05\norigin: [0.0, 0.0, 0.0]\nnegate: 0\n"
    b"occupied_thresh: 0.65\nfree_thresh: 0.196\n"
)


async def _upload(srv: Running, body: bytes) -> tuple[int, str]:
    async with srv.http(cookies={COOKIE_NAME: await srv.login(OPERATOR)}) as c:
        before = (await c.get("/api/map")).json()
        r = await c.post("/api/map", files={"file": ("m.zip", body)})
        after = (await c.get("/api/map")).json()
        if r.status_code != 200:  # nothing lost: the live map keeps its geometry
            assert {k: v for k, v in after.items() if k != "map_version"} == {
                k: v for k, v in before.items() if k != "map_version"
            }
        return r.status_code, r.text


async def test_billion_laughs_in_a_map_upload_gets_a_short_422(server: Running) -> None:
    lines = ["a0: &a0 [" + ",".join(["lol"] * 9) + "]"]
    lines += [f"a{i}: &a{i} [" + ",".join([f"*a{i - 1}"] * 9) + "]" for i in range(1, 9)]
    bomb = ("\n".join(lines) + "\n").encode() + _YAML.replace(b"image: map.pgm", b"image: *a8")
    status, text = await _upload(server, _zip(bomb, _PGM))
    assert status == 422 and len(text) < 1000 and "not allowed" in text


async def test_tiny_resolution_in_a_map_upload_is_refused(server: Running) -> None:
    status, text = await _upload(server, _zip(_YAML.replace(b"0.05", b"1.0e-300"), _PGM))
    assert status == 422 and "resolution" in text


async def test_a_far_origin_in_a_map_upload_is_refused(server: Running) -> None:
    status, text = await _upload(server, _zip(_YAML.replace(b"[0.0, 0.0, 0.0]", b"[1.0e+9, 0.0, 0.0]"), _PGM))
    assert status == 422 and "origin" in text and len(text) < 1000


async def test_a_map_beyond_the_size_limit_is_refused_before_decoding(server: Running) -> None:
    huge = b"P5\n8000 8000\n255\n" + bytes(1000)  # the header claims 64 M cells
    status, text = await _upload(server, _zip(_YAML, huge))
    assert status == 422 and "exceed the limit" in text


async def test_the_largest_legal_map_uploads_and_streams(server: Running) -> None:
    from server.http.map import MAX_MAP_CELLS

    side = int(MAX_MAP_CELLS**0.5)
    grid = OccupancyGrid.from_occupancy(np.full((side, side), -1, np.int8), 0.05, -50.0, -50.0)
    status, _ = await _upload(server, mapfiles.map_zip_bytes(grid))
    assert status == 200
    ws = await server.ws(await server.login(OPERATOR))
    snap = await ws.wait_type("MapSnapshot", 20000)
    assert (snap["msg"].width, snap["msg"].height) == (side, side)
    await ws.close()
    await alive(server)


async def test_the_heavy_revision_is_refused_and_nothing_is_stored(server: Running) -> None:
    points = [[i * 0.1, (i % 2) * 0.1] for i in range(1024)]
    body = {"shapes": [{"kind": "brush", "points_m": points, "radius_m": 5.0, "value": "occupied"}]}
    async with server.http(cookies={COOKIE_NAME: await server.login(OPERATOR)}) as c:
        r = await c.post(
            "/api/revisions", content=json.dumps(body), headers={"Content-Type": "application/json"}
        )
        assert r.status_code == 422 and "paints" in r.json()["detail"], r.text
        assert (await c.get("/api/revisions")).json()["revisions"] == []
    await alive(server)
