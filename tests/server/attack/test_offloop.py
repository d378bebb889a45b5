"""Slow work runs in the bounded pools, never on the loop: with the export pool's worker
held, a map download waits for it while the server goes on answering; full, it is refused."""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Callable

from server.app_state import get_state
from server.http.auth import COOKIE_NAME
from tests.server.attack.conftest import alive
from tests.server.harness import OPERATOR, Running
from tests.util import MS


async def _until(pred: Callable[[], bool], timeout_ms: float = 5000) -> None:
    deadline = time.monotonic() + timeout_ms * MS
    while not pred():
        assert time.monotonic() < deadline, "timed out"
        await asyncio.sleep(5 * MS)  # polling a counter another task moves, not a timed wait


async def test_a_map_download_waits_for_the_export_pool_not_the_loop(server: Running) -> None:
    pool = get_state(server.app).need_exports()
    gate = threading.Event()
    holder = asyncio.ensure_future(pool.run(gate.wait, 5))  # the one worker, held
    fillers: list[asyncio.Future[bool]] = []
    async with server.http(cookies={COOKIE_NAME: await server.login(OPERATOR)}) as c:
        try:
            await _until(lambda: pool.pending == 1)
            downloads = [asyncio.ensure_future(c.get(p)) for p in ("/api/map.png", "/api/map.zip")]
            await _until(lambda: pool.pending == 3)  # both encodes queued behind the held worker
            await alive(server)  # the loop answers meanwhile
            assert (await c.get("/api/map")).status_code == 200
            assert not any(d.done() for d in downloads)
            while pool.pending < 4:  # fill the pool's waiting places
                n = pool.pending
                fillers.append(asyncio.ensure_future(pool.run(gate.wait, 5)))
                await _until(lambda: pool.pending > n)  # noqa: B023 - awaited before n changes
            r = await c.get("/api/map.png")
            assert r.status_code == 503 and int(r.headers["retry-after"]) >= 1
        finally:
            gate.set()
        png, zipped = await asyncio.gather(*downloads)
        await asyncio.gather(holder, *fillers)
    assert png.status_code == 200 and png.content.startswith(b"\x89PNG")
    assert zipped.status_code == 200 and zipped.content.startswith(b"PK")
    await _until(lambda: pool.pending == 0)
    await alive(server)
