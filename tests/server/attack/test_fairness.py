"""Fair limits: connection caps with slots kept for operators; login throttling by address."""

from __future__ import annotations

import asyncio

import httpx
from websockets.exceptions import InvalidStatus

from server.app_state import get_state
from tests.server.attack.conftest import alive
from tests.server.harness import OPERATOR, OPERATOR2, VIEWER, Running


async def test_one_viewer_cannot_take_every_socket(server: Running) -> None:
    cookie = await server.login(VIEWER)
    opened, refused = [], 0
    for _ in range(64):
        try:
            opened.append(await server.ws(cookie))
        except InvalidStatus as exc:
            assert exc.response.status_code == 403
            refused += 1
    try:
        hub = server.runtime.hub
        assert len(opened) == hub.max_per_user and refused == 64 - hub.max_per_user
        admin = await server.ws(await server.login(OPERATOR))
        assert (await admin.wait_type("Hello"))["role"] == "operator"
        await admin.close()
    finally:
        await asyncio.gather(*(c.close() for c in opened))
    await alive(server)


async def test_one_address_cannot_take_every_socket_under_several_names(server: Running) -> None:
    hub = server.runtime.hub
    names = [VIEWER, OPERATOR2]  # each under its own per-user cap: only the address cap binds
    assert hub.max_per_address <= 2 * hub.max_per_user < hub.max_clients
    cookies = [await server.login(u) for u in names]
    opened, refused = [], []
    for i in range(hub.max_per_address + 4):
        try:
            opened.append(await server.ws(cookies[i % 2], local_addr=("127.0.0.5", 0)))
        except InvalidStatus as exc:
            refused.append(exc.response.status_code)
    try:
        assert len(opened) == hub.max_per_address and refused == [403] * 4
        # The same names from another address still get in, and so does the admin.
        other = await server.ws(cookies[0], local_addr=("127.0.0.6", 0))
        admin = await server.ws(await server.login(OPERATOR), local_addr=("127.0.0.6", 0))
        assert (await other.wait_type("Hello"))["role"] == "viewer"
        assert (await admin.wait_type("Hello"))["role"] == "operator"
        await asyncio.gather(other.close(), admin.close())
    finally:
        await asyncio.gather(*(c.close() for c in opened))
    await alive(server)


def _from(srv: Running, address: str) -> httpx.AsyncClient:
    transport = httpx.AsyncHTTPTransport(local_address=address)
    return srv.http(transport=transport)


async def test_a_failing_address_cannot_lock_the_admin_out(server: Running) -> None:
    async with _from(server, "127.0.0.2") as attacker:
        codes = [
            (
                await attacker.post("/api/login", json={"username": OPERATOR[0], "password": f"guess-{i}"})
            ).status_code
            for i in range(12)
        ]
        assert codes[:5] == [401] * 5 and set(codes[5:]) == {429}
        r = await attacker.post("/api/login", json={"username": OPERATOR[0], "password": OPERATOR[1]})
        assert r.status_code == 429  # the failing address waits, even with the right password
    async with _from(server, "127.0.0.3") as admin:  # an address that is not failing
        r = await admin.post("/api/login", json={"username": OPERATOR[0], "password": OPERATOR[1]})
        assert r.status_code == 200


async def test_a_failing_address_backs_off(server: Running) -> None:
    async with _from(server, "127.0.0.4") as spray:
        codes = []
        for i in range(14):  # a different name each time: only the address rule applies
            r = await spray.post("/api/login", json={"username": f"user{i}", "password": "x" * 8})
            codes.append(r.status_code)
        assert codes[:10] == [401] * 10 and 429 in codes[10:]
        r = await spray.post("/api/login", json={"username": "userx", "password": "x" * 8})
        assert r.status_code == 429 and int(r.headers["retry-after"]) >= 1


async def test_a_login_flood_is_bounded_and_refused_with_503(server: Running) -> None:
    async def one(i: int) -> int:
        async with _from(server, f"127.0.1.{i + 1}") as c:
            r = await c.post("/api/login", json={"username": VIEWER[0], "password": VIEWER[1]})
            if r.status_code == 503:
                assert r.headers["retry-after"] == "1"
            return r.status_code

    codes = await asyncio.gather(*(one(i) for i in range(40)))
    assert set(codes) <= {200, 503} and 200 in codes
    assert get_state(server.app).need_auth().hash_pool.pending == 0
    pool = get_state(server.app).need_auth().hash_pool
    assert pool.refused == codes.count(503)
    await alive(server)


async def test_the_pool_refuses_beyond_its_bound(server: Running) -> None:
    pool = get_state(server.app).need_auth().hash_pool
    gate = asyncio.Event()
    loop = asyncio.get_running_loop()

    def blocked() -> None:
        fut = asyncio.run_coroutine_threadsafe(gate.wait(), loop)
        fut.result(5)

    jobs = [asyncio.ensure_future(pool.run(blocked)) for _ in range(8)]
    await asyncio.sleep(0)  # one yield so the eight jobs start (not a timed wait)
    async with server.http() as c:
        r = await c.post("/api/login", json={"username": VIEWER[0], "password": VIEWER[1]})
        assert r.status_code == 503
    gate.set()
    await asyncio.gather(*jobs)
    async with server.http() as c:
        r = await c.post("/api/login", json={"username": VIEWER[0], "password": VIEWER[1]})
        assert r.status_code == 200
