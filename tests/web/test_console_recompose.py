"""A re-composition reaches the console: after the submaps move (a stand-in for a loop
closure, done on the server's loop), the console's map moves with them and its version rises,
without a reload."""

from __future__ import annotations

import dataclasses
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from server.app import create_app
from server.app_state import get_state
from server.bench.server import _shift_submaps
from server.settings import ServerSettings, Settings
from tests.server.harness import VIEWER, make_users
from tests.util import MS, free_port
from tests.web.app_thread import ThreadServer, serve_in_thread
from tests.web.test_console_e2e import SHOTS, open_console

pytestmark = pytest.mark.browser

WAIT_MS = 20_000 * MS * 1000  # Playwright takes milliseconds; the machine is shared


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ThreadServer]:
    state: Path = tmp_path_factory.mktemp("recompose-state")
    make_users(state)
    port = free_port()
    settings = Settings(
        server=dataclasses.replace(ServerSettings(), port=port, state_dir=str(state), sim=True, viz3d=False)
    )
    app = create_app(settings)
    with serve_in_thread(app, port, "recompose-server") as loop:
        yield ThreadServer(f"http://127.0.0.1:{port}", port, app, loop)


def console_cells(page: Any) -> tuple[int, np.ndarray]:
    version, w, h, cells = page.evaluate(
        "(() => { const g = window.amr.view.grid;"
        " return [g.version, g.width, g.height, Array.from(g.cells)]; })()"
    )
    return int(version), np.asarray(cells, dtype=np.int16).reshape(h, w)


def test_a_recomposition_moves_the_console_map_and_raises_its_version(
    browser: Any, server: ThreadServer
) -> None:
    errors: list[str] = []
    runtime = get_state(server.app).need_runtime()
    assert runtime.mapper.config.pose_source == "scanmatch"
    page = open_console(browser, server, VIEWER, errors)
    try:
        # Mapping under way: submaps exist and the console shows walls.
        page.wait_for_function(
            "window.amr && window.amr.view.grid && window.amr.view.grid.cells.some((v) => v > 65)",
            timeout=WAIT_MS,
        )
        assert server.call(lambda: len(runtime.mapper.submaps.submaps)) >= 1
        swapped = threading.Event()
        streamed = runtime.recomposer.on_tiles

        def on_tiles(tiles: set[tuple[int, int]]) -> None:
            streamed(tiles)  # the runtime's own: the delta to every console
            swapped.set()

        server.call(lambda: setattr(runtime.recomposer, "on_tiles", on_tiles))
        v0, before = console_cells(page)
        SHOTS.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(SHOTS / "recompose-before.png"))
        # Every submap 0.3 m east (and 1 degree): the next scan re-composes the map.
        server.call(lambda: _shift_submaps(runtime, 1.0))
        assert swapped.wait(WAIT_MS / 1000), "no re-composition was swapped in"
        target = server.call(lambda: runtime.hub.stream.version)
        page.wait_for_function("(v) => window.amr.view.grid.version >= v", arg=target, timeout=WAIT_MS)
        v1, after = console_cells(page)
        page.screenshot(path=str(SHOTS / "recompose-after.png"))
        assert v1 > v0 and after.shape == before.shape
        walls_before = before > 65
        walls_after = after > 65
        # The walls moved: they overlap the old walls far less than the old walls shifted
        # by the whole cells nearest the 0.3 m the submaps moved.
        res = server.call(lambda: runtime.mapper.grid.resolution_m)
        shift = round(0.3 / res)
        stay = (walls_after & walls_before).sum() / walls_before.sum()
        moved = (walls_after[:, shift:] & walls_before[:, :-shift]).sum() / walls_before.sum()
        assert moved > stay and moved > 0.3
        assert errors == []
    finally:
        page.context.close()
