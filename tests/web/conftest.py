"""Browser-test fixtures: system Chromium through Playwright, and small HTTP servers."""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Iterator
from dataclasses import dataclass

import pytest
import uvicorn
from fastapi import FastAPI
from fastapi.responses import HTMLResponse
from fastapi.staticfiles import StaticFiles

from tests.util import MS, REPO_ROOT, free_port

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
WEB = REPO_ROOT / "web"


@pytest.fixture(scope="module")
def browser() -> Iterator[object]:
    """One headless Chromium per test module (launching costs about a second)."""
    sync_api = pytest.importorskip("playwright.sync_api")
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        try:
            yield b
        finally:
            b.close()


@dataclass
class ThreadedServer:
    base: str
    server: uvicorn.Server
    thread: threading.Thread

    def stop(self) -> None:
        self.server.should_exit = True
        self.thread.join(5000 * MS)


def serve_in_thread(app: FastAPI, host: str = "127.0.0.1") -> ThreadedServer:
    """Run ``app`` under a real uvicorn on a free port of ``host`` (default loopback), in a thread."""
    port = free_port()
    config = uvicorn.Config(app, host=host, port=port, log_level="warning", lifespan="off")
    server = uvicorn.Server(config)
    started = threading.Event()

    def run() -> None:
        async def main() -> None:
            task = asyncio.create_task(server.serve())
            while not server.started and not task.done():  # noqa: ASYNC110 (uvicorn has only a flag)
                await asyncio.sleep(5 * MS)
            started.set()
            await task

        asyncio.run(main())

    thread = threading.Thread(target=run, name=f"uvicorn-{port}", daemon=True)
    thread.start()
    if not started.wait(10_000 * MS):
        raise RuntimeError("test server did not start")
    return ThreadedServer(f"http://{host}:{port}", server, thread)


BLANK = "<!doctype html><html><head><meta charset='utf-8'></head><body></body></html>"


@pytest.fixture(scope="module")
def static_site() -> Iterator[str]:
    """The web/ folder over HTTP plus a blank page at /__blank, for unit-testing JS modules."""
    app = FastAPI()

    @app.get("/__blank", response_class=HTMLResponse)
    def blank() -> str:
        return BLANK

    app.mount("/", StaticFiles(directory=WEB), name="web")
    srv = serve_in_thread(app)
    try:
        yield srv.base
    finally:
        srv.stop()
