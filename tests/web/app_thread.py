"""One app under a real uvicorn on its own thread and event loop, for browser tests that
also need the app object (and its loop) in the test process."""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import threading
from collections.abc import Iterator
from concurrent.futures import Future
from typing import Any

import pytest
import uvicorn

from tests.util import MS


@contextlib.contextmanager
def serve_in_thread(app: Any, port: int, name: str) -> Iterator[asyncio.AbstractEventLoop]:
    """Serve ``app`` on 127.0.0.1:``port``; yields the server's event loop once it listens,
    and stops the server and joins its thread on exit."""
    srv = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning", lifespan="on"))
    started = threading.Event()
    loops: list[asyncio.AbstractEventLoop] = []

    def run() -> None:
        async def main() -> None:
            loops.append(asyncio.get_running_loop())
            task = asyncio.create_task(srv.serve())
            while not srv.started and not task.done():  # noqa: ASYNC110 (uvicorn has only a flag)
                await asyncio.sleep(5 * MS)
            started.set()
            await task

        asyncio.run(main())

    thread = threading.Thread(target=run, name=name, daemon=True)
    thread.start()
    if not started.wait(60_000 * MS) or not srv.started:
        pytest.fail(f"the test server ({name}) did not start")
    try:
        yield loops[0]
    finally:
        srv.should_exit = True
        thread.join(30_000 * MS)


@dataclasses.dataclass
class ThreadServer:
    """A served app as the browser tests see it: its URL and port, the app, and its loop."""

    base: str
    port: int
    app: Any
    loop: asyncio.AbstractEventLoop

    def call(self, fn: Any) -> Any:
        """Run ``fn()`` on the server's loop (where the runtime lives) and return its result."""

        async def run() -> Any:
            return fn()

        fut: Future[Any] = asyncio.run_coroutine_threadsafe(run(), self.loop)
        return fut.result(timeout=10)
