"""``/viser/``: the only way a browser reaches the 3D view.

viser listens on a random 127.0.0.1 port behind a Host + per-start secret gate (see
:mod:`server.sinks.viz3d` and :mod:`server.sinks.viser_gate`), with no session or Origin
check of its own, so this router puts the console's checks in front of it and passes the
secret upstream:

* HTTP ``GET /viser/...`` is fetched from viser's loopback port and returned.
* The websocket ``/viser/`` is authorised *before* ``accept()`` (a refused handshake gets
  HTTP 403), then relayed frame by frame to viser's websocket with the client's
  ``viser-v*`` subprotocol.
* Client frames asking viser to open a public share tunnel (``ShareUrlRequest``) are
  dropped, as are frames that are not viser messages at all.

The router is built with injected callables so it stays independent of the auth module:
``authorize_http(request) -> bool`` and ``authorize_ws(websocket) -> bool``.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Callable

import httpx
import msgspec
import websockets
from fastapi import APIRouter, Request, Response, WebSocket
from starlette.websockets import WebSocketDisconnect

from server.sinks.viser_gate import SECRET_HEADER

# Headers that describe one hop only, plus the ones Starlette recomputes.
_HOP_HEADERS = {
    "connection",
    "keep-alive",
    "transfer-encoding",
    "content-length",
    "content-encoding",
    "upgrade",
    "proxy-authenticate",
    "proxy-authorization",
    "te",
    "trailer",
}
_MAX_FRAME_BYTES = 50 * 1024 * 1024


def is_allowed_client_frame(data: bytes) -> bool:
    """True for a viser client message other than a share-tunnel request."""
    try:
        decoded = msgspec.msgpack.decode(data)
    except msgspec.DecodeError:
        return False
    kind = decoded.get("type") if isinstance(decoded, dict) else None
    return isinstance(kind, str) and kind != "ShareUrlRequest"


def make_viser_router(
    get_port: Callable[[], int | None],
    authorize_http: Callable[[Request], bool],
    authorize_ws: Callable[[WebSocket], bool],
    get_secret: Callable[[], str | None] = lambda: None,
) -> APIRouter:
    """Build the ``/viser/`` router.

    Args:
        get_port: returns viser's loopback port, or None while the 3D view is off.
        authorize_http: session check for HTTP requests.
        authorize_ws: session + Origin check for the websocket handshake.
        get_secret: the 3D view's per-start secret (``server.sinks.viser_gate``), sent upstream.
    """
    router = APIRouter()

    def upstream_headers() -> dict[str, str]:
        secret = get_secret()
        return {} if secret is None else {SECRET_HEADER: secret}

    @router.get("/viser", include_in_schema=False)
    async def viser_root_redirect(request: Request) -> Response:
        if not authorize_http(request):
            return Response("login required", status_code=401)
        return Response(status_code=307, headers={"location": "/viser/"})

    @router.get("/viser/{path:path}", include_in_schema=False)
    async def viser_http(path: str, request: Request) -> Response:
        if not authorize_http(request):
            return Response("login required", status_code=401)
        port = get_port()
        if port is None:
            return Response("the 3D view is not running", status_code=503)
        url = f"http://127.0.0.1:{port}/{path}"
        async with httpx.AsyncClient(timeout=10.0) as client:
            try:
                upstream = await client.get(
                    url, params=dict(request.query_params), headers=upstream_headers()
                )
            except httpx.HTTPError as exc:
                return Response(f"3D view unreachable: {exc}", status_code=502)
        headers = {k: v for k, v in upstream.headers.items() if k.lower() not in _HOP_HEADERS}
        return Response(upstream.content, status_code=upstream.status_code, headers=headers)

    # viser's client derives its websocket URL from the page URL, with or without the slash.
    @router.websocket("/viser")
    @router.websocket("/viser/")
    async def viser_ws(websocket: WebSocket) -> None:
        if not authorize_ws(websocket):
            await websocket.close(code=1008)
            return
        port = get_port()
        if port is None:
            await websocket.close(code=1013)
            return
        subprotocols = [p for p in websocket.scope.get("subprotocols", []) if p.startswith("viser-v")]
        try:
            upstream = await websockets.connect(
                f"ws://127.0.0.1:{port}/",
                subprotocols=[websockets.Subprotocol(p) for p in subprotocols] or None,
                additional_headers=upstream_headers(),
                max_size=_MAX_FRAME_BYTES,
                compression=None,
                open_timeout=10,
            )
        except (OSError, websockets.InvalidHandshake, TimeoutError):
            await websocket.close(code=1011)
            return
        await websocket.accept(subprotocol=upstream.subprotocol)
        try:
            await _relay(websocket, upstream)
        finally:
            await upstream.close()
            with contextlib.suppress(RuntimeError):
                await websocket.close()

    return router


async def _relay(client: WebSocket, upstream: websockets.ClientConnection) -> None:
    async def downstream() -> None:
        async for message in upstream:
            if isinstance(message, bytes):
                await client.send_bytes(message)
            else:
                await client.send_text(message)

    async def upstream_pump() -> None:
        while True:
            try:
                message = await client.receive()
            except WebSocketDisconnect:
                return
            if message["type"] == "websocket.disconnect":
                return
            data = message.get("bytes")
            if data is None or len(data) > _MAX_FRAME_BYTES or not is_allowed_client_frame(data):
                continue
            await upstream.send(data)

    tasks = [asyncio.create_task(downstream()), asyncio.create_task(upstream_pump())]
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for task in tasks:
            task.cancel()
        for task in tasks:
            with contextlib.suppress(
                asyncio.CancelledError, websockets.ConnectionClosed, WebSocketDisconnect, RuntimeError
            ):
                await task
