"""Attacks with request bodies: limits and the session check come before any reading."""

from __future__ import annotations

import asyncio
import os
from collections.abc import AsyncIterator

import httpx

from server.http.auth import COOKIE_NAME
from tests.server.attack.conftest import alive, body_json, raw_request
from tests.server.harness import OPERATOR, Running


def _rss_mib() -> float:
    with open(f"/proc/{os.getpid()}/status", encoding="ascii") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    raise AssertionError("no VmRSS")


def _head(srv: Running, path: str, extra: str) -> str:
    return (
        f"POST {path} HTTP/1.1\r\nHost: 127.0.0.1:{srv.port}\r\nOrigin: {srv.origin}\r\n"
        f"Content-Type: application/json\r\n{extra}\r\n"
    )


async def test_200_mib_unauthenticated_json_is_refused_by_its_length(server: Running) -> None:
    before = _rss_mib()
    replies = await asyncio.gather(
        *(
            raw_request(server.port, _head(server, "/api/recording", "Content-Length: 209715200\r\n"), b"{")
            for _ in range(4)
        )
    )
    for status, body in replies:
        assert status == 413 and "exceeds" in str(body_json(body)["detail"])
    assert _rss_mib() - before < 50  # nothing was read or buffered
    await alive(server)


async def test_unauthenticated_chunked_body_gets_401_before_it_is_read(server: Running) -> None:
    # The body never ends: a 401 proves the server did not wait to read it.
    head = _head(server, "/api/revisions", "Transfer-Encoding: chunked\r\n")
    chunk = b'{"shapes": [[[['
    status, body = await raw_request(server.port, head, b"%x\r\n%s\r\n" % (len(chunk), chunk))
    assert status == 401 and body_json(body)["detail"] == "not logged in"
    await alive(server)


async def test_logged_in_chunked_body_is_cut_at_the_json_limit(server: Running) -> None:
    cookie = await server.login(OPERATOR)

    async def endless() -> AsyncIterator[bytes]:
        yield b'{"action": "'
        for _ in range(200):
            yield b"x" * 4096

    async with server.http(cookies={COOKIE_NAME: cookie}) as c:
        try:
            r = await c.post(
                "/api/recording", content=endless(), headers={"Content-Type": "application/json"}
            )
            assert r.status_code == 413
        except (httpx.RemoteProtocolError, httpx.ReadError, httpx.WriteError):
            pass  # the server answered 413 and closed while the client was still sending
        assert (await c.get("/api/status")).status_code == 200
    await alive(server)


async def test_map_upload_beyond_the_documented_maximum_is_refused_by_length(server: Running) -> None:
    cookie = await server.login(OPERATOR)
    head = _head(
        server, "/api/map", f"Cookie: {COOKIE_NAME}={cookie}\r\nContent-Length: {64 * 1024 * 1024}\r\n"
    )
    status, body = await raw_request(server.port, head, b"--x")
    assert status == 413 and "exceeds" in str(body_json(body)["detail"])
    await alive(server)


async def test_unauthenticated_map_upload_is_401_before_reading(server: Running) -> None:
    head = _head(server, "/api/map", f"Content-Length: {20 * 1024 * 1024}\r\n")
    status, _ = await raw_request(server.port, head, b"--x")
    assert status == 401
    await alive(server)


async def test_a_bad_content_length_is_refused(server: Running) -> None:
    status, _ = await raw_request(server.port, _head(server, "/api/login", "Content-Length: -5\r\n"))
    assert status == 400
    await alive(server)
