"""``server/bench/control_clients.py``: a load's process reports ready and stops on its flag,
and a load that fails fails its process."""

from __future__ import annotations

import asyncio
import threading

import pytest

from server.bench import control_clients as clients
from tests.util import MS


def test_a_load_runs_until_its_stop_flag_is_set() -> None:
    stop, ready = threading.Event(), threading.Event()
    seen_stop = threading.Event()

    async def load(target: clients.Target, stop_: asyncio.Event, ready_: clients.Ready) -> None:
        ready_()
        await stop_.wait()
        seen_stop.set()

    async def main() -> None:
        task = asyncio.create_task(clients._run_load(load, clients.Target("http://x", 1), stop, ready))
        assert await asyncio.to_thread(ready.wait, 1000 * MS)
        assert not task.done()
        stop.set()
        await asyncio.wait_for(task, 1000 * MS)

    asyncio.run(main())
    assert seen_stop.is_set()


def test_a_failing_load_raises_out_of_its_process_body() -> None:
    async def load(target: clients.Target, stop_: asyncio.Event, ready_: clients.Ready) -> None:
        raise ConnectionRefusedError("no server")

    target = clients.Target("http://x", 1)
    with pytest.raises(ConnectionRefusedError):
        asyncio.run(clients._run_load(load, target, threading.Event(), threading.Event()))


def test_idle_is_ready_at_once_and_every_load_is_named() -> None:
    ready = threading.Event()
    clients.load_main("idle", clients.Target("http://x", 1), threading.Event(), ready)
    assert ready.is_set()
    assert clients.LOADS["idle"] is None
    assert all(callable(v) for k, v in clients.LOADS.items() if k != "idle")
