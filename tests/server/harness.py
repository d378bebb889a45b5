"""A real uvicorn running ``create_app`` in the test's event loop, and websocket/HTTP clients."""

from __future__ import annotations

import asyncio
import contextlib
import json
import time
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import httpx
import uvicorn
from websockets.asyncio.client import ClientConnection, connect
from websockets.typing import Origin

from server.app import USERS_FILE, create_app
from server.app_state import get_state
from server.cli.serve import WS_MAX_FRAME_BYTES
from server.control.runtime import RobotRuntime
from server.http.auth import COOKIE_NAME, UserStore
from server.http.netnames import IPV6_WILDCARDS, dual_stack_socket
from server.settings import PersistenceSettings, Settings
from server.stream import protocol_binary as pb
from tests.util import MS, free_port

OPERATOR = ("olga", "operator-pass-1")
OPERATOR2 = ("oscar", "operator-pass-2")
VIEWER = ("vera", "viewer-pass-1")


def make_users(state_dir: Path) -> None:
    users = UserStore(state_dir / USERS_FILE)
    users.set_user(*OPERATOR, "operator")
    users.set_user(*OPERATOR2, "operator")
    users.set_user(*VIEWER, "viewer")


@dataclass
class Running:
    app: Any
    port: int
    state_dir: Path

    @property
    def base(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    @property
    def origin(self) -> str:
        return self.base

    @property
    def runtime(self) -> RobotRuntime:
        return get_state(self.app).need_runtime()

    def http(self, **kw: Any) -> httpx.AsyncClient:
        headers = {"Origin": self.origin, **kw.pop("headers", {})}
        return httpx.AsyncClient(base_url=self.base, headers=headers, timeout=5000 * MS, **kw)

    async def login(self, user: tuple[str, str]) -> str:
        async with self.http() as c:
            r = await c.post("/api/login", json={"username": user[0], "password": user[1]})
            assert r.status_code == 200, r.text
            return r.cookies[COOKIE_NAME]

    async def ws(self, cookie: str | None, origin: str | None = None, **kw: Any) -> WsClient:
        headers = {"Cookie": f"{COOKIE_NAME}={cookie}"} if cookie else {}
        conn = await connect(
            f"ws://127.0.0.1:{self.port}/ws",
            origin=Origin(origin or self.origin),
            additional_headers=headers,
            open_timeout=5000 * MS,
            **kw,
        )
        return WsClient(conn)


@asynccontextmanager
async def running_server(
    state_dir: Path,
    settings: Settings | None = None,
    users: bool = True,
    viz3d: bool = False,
    bind: str = "127.0.0.1",
    **app_kw: Any,
) -> AsyncIterator[Running]:
    """Start the app under uvicorn on a free port (the 3D view off unless asked); stop it on exit.

    ``bind``: the address uvicorn listens on and ``server.host`` (``0.0.0.0`` for LAN tests).
    """
    port = free_port()
    base = settings or Settings()
    settings = replace(
        base,
        server=replace(base.server, host=bind, port=port, state_dir=str(state_dir), sim=True, viz3d=viz3d),
        persistence=base.persistence if settings is not None else PersistenceSettings(autosave_period_s=0.5),
    )
    state_dir.mkdir(parents=True, exist_ok=True)  # noqa: ASYNC240 - test set-up, before the server runs
    if users:
        make_users(state_dir)
    app = create_app(settings, **app_kw)
    config = uvicorn.Config(
        app,
        host=bind,
        port=port,
        ws_max_size=WS_MAX_FRAME_BYTES,
        ws_per_message_deflate=False,
        log_level="warning",
        lifespan="on",
    )
    server = uvicorn.Server(config)
    # "::" as serve does it: one socket for IPv6 and IPv4
    sockets = [dual_stack_socket(port)] if bind in IPV6_WILDCARDS else None
    task = asyncio.create_task(server.serve(sockets=sockets))
    deadline = time.monotonic() + 20000 * MS
    while not server.started:
        if task.done():
            task.result()
            raise RuntimeError("server stopped during start-up")
        assert time.monotonic() < deadline, "server did not start"
        await asyncio.sleep(10 * MS)
    try:
        yield Running(app, port, state_dir)
    finally:
        server.should_exit = True
        await asyncio.wait_for(task, 20000 * MS)


def decode(frame: str | bytes) -> dict[str, Any]:
    """A server frame as a dict with ``type`` (binary frames decoded too)."""
    if isinstance(frame, str):
        d: dict[str, Any] = json.loads(frame)
        return d
    msg = pb.decode(frame)
    return {"type": type(msg).__name__, "msg": msg}


@dataclass
class WsClient:
    """Reads every frame in the background; tests wait on conditions over what arrived."""

    conn: ClientConnection
    received: list[tuple[float, dict[str, Any]]] = field(default_factory=list)
    #: Acknowledge every JPEG-lane ``VideoFrame`` as the console does (its flow control).
    ack_video: bool = False
    closed: asyncio.Event = field(default_factory=asyncio.Event)
    _new: asyncio.Event = field(default_factory=asyncio.Event)
    _task: asyncio.Task[None] | None = None

    def __post_init__(self) -> None:
        self._task = asyncio.create_task(self._read())

    async def _read(self) -> None:
        try:
            async for frame in self.conn:
                msg = decode(frame)
                self.received.append((time.monotonic(), msg))
                self._new.set()
                if self.ack_video and msg["type"] == "VideoFrame":
                    await self.conn.send(json.dumps({"type": "VideoAck", "seq": msg["msg"].seq}))
        except Exception:  # the connection ended (closed by either side)
            pass
        finally:
            self.closed.set()
            self._new.set()

    def of(self, type_name: str) -> list[dict[str, Any]]:
        return [m for _, m in self.received if m["type"] == type_name]

    def last(self, type_name: str) -> dict[str, Any] | None:
        msgs = self.of(type_name)
        return msgs[-1] if msgs else None

    async def wait_for(
        self, pred: Callable[[WsClient], Any], timeout_ms: float = 5000, what: str = "condition"
    ) -> Any:
        deadline = time.monotonic() + timeout_ms * MS
        while True:
            value = pred(self)
            if value:
                return value
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise AssertionError(f"timed out waiting for {what}")
            self._new.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._new.wait(), remaining)

    async def wait_type(self, type_name: str, timeout_ms: float = 5000, after: int = 0) -> dict[str, Any]:
        def pred(c: WsClient) -> dict[str, Any] | None:
            msgs = [m for _, m in c.received[after:] if m["type"] == type_name]
            return msgs[0] if msgs else None

        result: dict[str, Any] = await self.wait_for(pred, timeout_ms, type_name)
        return result

    async def send(self, msg: dict[str, Any] | str) -> None:
        await self.conn.send(msg if isinstance(msg, str) else json.dumps(msg))

    async def close(self) -> None:
        await self.conn.close()
        if self._task is not None:
            await self._task
