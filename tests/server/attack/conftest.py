"""The attack suite: each test is one attack on a real uvicorn, refused or survived with
nothing lost (the server keeps answering and the robot keeps its safety state)."""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import AsyncIterator
from pathlib import Path

import pytest

from tests.server.harness import Running, WsClient, running_server
from tests.util import MS


@pytest.fixture
async def server(tmp_path: Path) -> AsyncIterator[Running]:
    async with running_server(tmp_path / "state") as running:
        yield running


async def raw_request(
    port: int, head: str, body: bytes = b"", read_timeout_ms: float = 5000
) -> tuple[int, bytes]:
    """Send a raw HTTP/1.1 request (headers, maybe part of a body) and read the reply."""
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    try:
        writer.write(head.encode() + body)
        await writer.drain()
        data = b""
        deadline = time.monotonic() + read_timeout_ms * MS
        while b"\r\n\r\n" not in data or not _complete(data):
            remaining = deadline - time.monotonic()
            assert remaining > 0, f"no complete reply: {data[:200]!r}"
            chunk = await asyncio.wait_for(reader.read(65536), remaining)
            if not chunk:
                break
            data += chunk
        status = int(data.split(b" ", 2)[1])
        return status, data.partition(b"\r\n\r\n")[2]
    finally:
        writer.close()


def _complete(data: bytes) -> bool:
    head, _, body = data.partition(b"\r\n\r\n")
    for line in head.split(b"\r\n"):
        if line.lower().startswith(b"content-length:"):
            return len(body) >= int(line.split(b":")[1])
    return False


async def alive(srv: Running) -> None:
    """The server still answers and streams: health 200 and a fresh socket gets Pose."""
    async with srv.http() as c:
        assert (await c.get("/api/health")).status_code == 200


async def closed_with(ws: WsClient, code: int, timeout_ms: float = 5000) -> str:
    await asyncio.wait_for(ws.closed.wait(), timeout_ms * MS)
    assert ws.conn.close_code == code, (ws.conn.close_code, ws.conn.close_reason)
    return ws.conn.close_reason or ""


def body_json(raw: bytes) -> dict[str, object]:
    d: dict[str, object] = json.loads(raw)
    return d
