"""The 3D view adapter and its authenticated /viser/ proxy, with a real viser server and uvicorn."""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Iterator

import httpx
import msgspec
import numpy as np
import pytest
import uvicorn
import websockets
from fastapi import FastAPI, Request, WebSocket

from mapping.types import Pose2D
from server.sinks.viser_gate import SECRET_HEADER
from server.sinks.viser_proxy import is_allowed_client_frame, make_viser_router
from server.sinks.viz3d import MapFrame, Viz3D, occupancy_to_texture, yaw_to_wxyz
from tests.util import MS, free_port


def test_texture_is_flipped_palette_and_nearest_upsampled() -> None:
    occ = np.array([[0, 100, -1], [50, 0, 100]], dtype=np.int8)  # row 0 = lowest y
    tex = occupancy_to_texture(occ, max_px=6)
    assert tex.shape == (4, 6, 3)  # factor 2
    grey = tex[:, :, 0]
    # Top texture rows show the highest-y map row.
    assert grey[0].tolist() == [205, 205, 254, 254, 0, 0]
    assert grey[3].tolist() == [254, 254, 0, 0, 205, 205]
    assert (tex[:, :, 0] == tex[:, :, 2]).all()


def test_yaw_quaternion() -> None:
    w, x, y, z = yaw_to_wxyz(np.pi / 2)
    assert (x, y) == (0.0, 0.0)
    assert w == pytest.approx(np.sqrt(0.5)) and z == pytest.approx(np.sqrt(0.5))


def test_share_requests_and_garbage_are_dropped() -> None:
    assert not is_allowed_client_frame(msgspec.msgpack.encode({"type": "ShareUrlRequest"}))
    assert not is_allowed_client_frame(b"\xff\x00garbage")
    assert not is_allowed_client_frame(msgspec.msgpack.encode([1, 2]))
    assert is_allowed_client_frame(msgspec.msgpack.encode({"type": "ViewerCameraMessage", "fov": 1.0}))


@pytest.fixture(scope="module")
def served() -> Iterator[tuple[str, Viz3D]]:
    viz = Viz3D(map_period_s=0.0)
    viz.start()
    app = FastAPI()

    def ok_http(request: Request) -> bool:
        return request.cookies.get("session") == "ok"

    def ok_ws(websocket: WebSocket) -> bool:
        return websocket.cookies.get("session") == "ok"

    app.include_router(make_viser_router(lambda: viz.port, ok_http, ok_ws, lambda: viz.secret))
    port = free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    for _ in range(500):
        if server.started:
            break
        threading.Event().wait(10 * MS)
    assert server.started
    yield f"127.0.0.1:{port}", viz
    server.should_exit = True
    thread.join(timeout=5)
    viz.stop()


def test_http_needs_a_session_and_serves_viser(served: tuple[str, Viz3D]) -> None:
    addr, viz = served
    assert httpx.get(f"http://{addr}/viser/").status_code == 401
    proxied = httpx.get(f"http://{addr}/viser/", cookies={"session": "ok"})
    assert viz.secret is not None
    direct = httpx.get(f"http://127.0.0.1:{viz.port}/", headers={SECRET_HEADER: viz.secret})
    assert proxied.status_code == 200
    assert proxied.content == direct.content
    assert b"<html" in proxied.content.lower()


@pytest.mark.parametrize(
    "headers",
    [
        {},  # no secret: what any local page could send
        {"Host": "evil.example:{port}", SECRET_HEADER: "{secret}"},  # DNS rebinding
        {SECRET_HEADER: "wrong"},
    ],
)
def test_viser_port_refuses_foreign_hosts_and_missing_secrets(
    served: tuple[str, Viz3D], headers: dict[str, str]
) -> None:
    _, viz = served
    assert viz.secret is not None
    filled = {k: v.format(port=viz.port, secret=viz.secret) for k, v in headers.items()}
    assert httpx.get(f"http://127.0.0.1:{viz.port}/", headers=filled).status_code == 403


async def test_viser_websocket_refuses_a_direct_connection(served: tuple[str, Viz3D]) -> None:
    _, viz = served
    with pytest.raises(websockets.InvalidStatus) as exc:
        async with websockets.connect(
            f"ws://127.0.0.1:{viz.port}/", subprotocols=[websockets.Subprotocol("viser-v1.1.1")]
        ):
            pass
    assert exc.value.response.status_code == 403


async def test_websocket_needs_a_session(served: tuple[str, Viz3D]) -> None:
    addr, _ = served
    with pytest.raises(websockets.InvalidStatus) as exc:
        async with websockets.connect(
            f"ws://{addr}/viser/", subprotocols=[websockets.Subprotocol("viser-v1.1.1")]
        ):
            pass
    assert exc.value.response.status_code == 403


@pytest.mark.parametrize("path", ["/viser/", "/viser"])
async def test_websocket_relays_the_scene(served: tuple[str, Viz3D], path: str) -> None:
    addr, viz = served
    import viser

    viz.update_pose(Pose2D(1.0, 2.0, 0.3))
    occ = np.zeros((40, 60), dtype=np.int8)
    viz.update_map(MapFrame(occ, -3.0, -2.0, 0.1))
    async with websockets.connect(
        f"ws://{addr}{path}",
        subprotocols=[websockets.Subprotocol(f"viser-v{viser.__version__}")],
        additional_headers={"Cookie": "session=ok"},
        max_size=None,
    ) as ws:
        assert ws.subprotocol == f"viser-v{viser.__version__}"
        frame = await asyncio.wait_for(ws.recv(), timeout=5000 * MS)
        assert isinstance(frame, bytes) and len(frame) > 0
        # A share-tunnel request is swallowed by the proxy; the connection stays usable.
        await ws.send(msgspec.msgpack.encode({"type": "ShareUrlRequest"}))
        await ws.ping()
    for _ in range(300):
        if viz.maps_pushed and viz.poses_pushed:
            break
        await asyncio.sleep(10 * MS)
    assert viz.maps_pushed >= 1 and viz.poses_pushed >= 1


def test_texture_tints_hand_edits_in_the_2d_maps_colours() -> None:
    occ = np.array([[0, 100], [-1, 0]], dtype=np.int8)
    edited = np.array([[True, False], [False, False]])
    tex = occupancy_to_texture(occ, max_px=4, edited=edited)
    assert tex.shape == (4, 4, 3)
    # map row 0 (lowest y) is the bottom of the texture; its edited free cell is tinted
    assert tex[3, 0].tolist() == [(254 + 255) // 2, (254 + 140) // 2, 254 // 2]
    assert tex[3, 3].tolist() == [0, 0, 0] and tex[0, 0].tolist() == [205, 205, 205]
    assert (occupancy_to_texture(occ, max_px=4)[3, 0] == 254).all()
