"""``server/http/pool.py``: a bounded pool refuses at once beyond its bound, and recovers."""

from __future__ import annotations

import asyncio
import threading

import pytest

from server.http.pool import BoundedPool, PoolBusyError
from tests.util import MS


async def test_beyond_the_bound_is_refused_and_the_pool_recovers() -> None:
    pool = BoundedPool("t", workers=1, max_pending=2)
    release = threading.Event()
    started = threading.Event()

    def blocked() -> str:
        started.set()
        assert release.wait(5)
        return "done"

    first = asyncio.ensure_future(pool.run(blocked))
    second = asyncio.ensure_future(pool.run(lambda: "queued"))
    await asyncio.wait_for(asyncio.to_thread(started.wait, 5), 5000 * MS)
    assert pool.pending == 2
    with pytest.raises(PoolBusyError):
        await pool.run(lambda: "refused")
    assert pool.refused == 1
    release.set()
    assert await first == "done" and await second == "queued"
    assert pool.pending == 0 and await pool.run(lambda: 7) == 7
    pool.close()


async def test_an_exception_in_a_job_frees_its_slot() -> None:
    pool = BoundedPool("t", workers=1, max_pending=1)

    def boom() -> None:
        raise ValueError("bad")

    with pytest.raises(ValueError, match="bad"):
        await pool.run(boom)
    assert pool.pending == 0 and await pool.run(lambda: 1) == 1
    pool.close()
