"""Authorization follows every change: logout, passwd, demotion and removal end sessions
and close their open websockets with 1008, at once."""

from __future__ import annotations

import asyncio

from server.app import USERS_FILE
from server.http.auth import COOKIE_NAME, UserStore
from tests.server.attack.conftest import alive, closed_with
from tests.server.harness import OPERATOR2, VIEWER, Running


async def _status(srv: Running, cookie: str) -> int:
    async with srv.http(cookies={COOKIE_NAME: cookie}) as c:
        return (await c.get("/api/status")).status_code


async def test_logout_closes_the_open_socket(server: Running) -> None:
    cookie = await server.login(VIEWER)
    ws = await server.ws(cookie)
    await ws.wait_type("Pose")
    async with server.http(cookies={COOKIE_NAME: cookie}) as c:
        assert (await c.post("/api/logout")).status_code == 204
    assert "logged out" in await closed_with(ws, 1008)
    assert await _status(server, cookie) == 401
    await alive(server)


async def test_passwd_while_running_ends_the_old_sessions(server: Running) -> None:
    cookie = await server.login(OPERATOR2)
    ws = await server.ws(cookie)
    await ws.wait_type("Hello")
    other = await server.login(VIEWER)  # someone else's session is untouched
    # What `amr-console passwd oscar` does: rewrite the users file atomically.
    await asyncio.to_thread(
        UserStore(server.state_dir / USERS_FILE).set_user, OPERATOR2[0], "new-pass-123", "operator"
    )
    assert "password changed" in await closed_with(ws, 1008, 5000)
    assert await _status(server, cookie) == 401
    assert await _status(server, other) == 200
    async with server.http() as c:
        r = await c.post("/api/login", json={"username": OPERATOR2[0], "password": "new-pass-123"})
        assert r.status_code == 200


async def test_demotion_to_viewer_closes_the_driving_socket(server: Running) -> None:
    cookie = await server.login(OPERATOR2)
    ws = await server.ws(cookie)
    hello = await ws.wait_type("Hello")
    await ws.send({"type": "TakeLease"})
    await ws.wait_for(
        lambda c: any(m.get("holder_session") == hello["session_id"] for m in c.of("LeaseState")), 3000
    )
    users = UserStore(server.state_dir / USERS_FILE)
    await asyncio.to_thread(users.set_user, OPERATOR2[0], OPERATOR2[1], "viewer")
    assert "role changed" in await closed_with(ws, 1008)
    assert server.runtime.lease.holder is None  # the lease went with the socket
    again = await server.ws(await server.login(OPERATOR2))
    assert (await again.wait_type("Hello"))["role"] == "viewer"
    await again.send({"type": "TakeLease"})
    err = await again.wait_type("Error")
    assert err["msg_type"] == "TakeLease"
    await again.close()


async def test_removed_user_is_cut_off(server: Running) -> None:
    cookie = await server.login(VIEWER)
    ws = await server.ws(cookie)
    await ws.wait_type("Hello")
    assert await asyncio.to_thread(UserStore(server.state_dir / USERS_FILE).remove_user, VIEWER[0])
    assert "user removed" in await closed_with(ws, 1008)
    assert await _status(server, cookie) == 401
    await alive(server)
