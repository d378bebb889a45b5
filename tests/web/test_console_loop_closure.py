"""A real loop closure in the sim reaches the console.

The simulated robot (laser range noise and track slip three times the default, so the scan
matcher drifts measurably) is driven by an operator client (through the lease and the safety
supervisor, like a person watching it: the route follower sees the true pose) out of the
corridor, round the office table and back to the door, where it has been before. The scan
matcher's pose graph accepts a loop closure, the moved submaps are re-composed on the
server, and the console's map (a viewer's, in Chromium) changes in the re-composed area
without a reload while its map version rises.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import threading
import time
from collections.abc import Iterator
from contextlib import AsyncExitStack
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from websockets.asyncio.client import connect
from websockets.typing import Origin

from server.app import create_app
from server.app_state import get_state
from server.control.runtime import RobotRuntime
from server.control.safety_types import SafetyConfig
from server.http.auth import COOKIE_NAME
from server.settings import ServerSettings, Settings, SimSettings
from sim.robot import TrackParams
from sim.route import FollowerParams, RouteFollower
from sim.sensors import LaserParams
from sim.simulation import SimConfig
from tests.server.harness import OPERATOR, VIEWER, WsClient, make_users
from tests.util import MS, free_port
from tests.web.app_thread import ThreadServer, serve_in_thread
from tests.web.test_console_e2e import SHOTS, open_console

pytestmark = pytest.mark.browser

WAIT_MS = 20_000 * MS * 1000  # Playwright takes milliseconds; the machine is shared
#: Out of the corridor through the door, round the office table, back to the door.
ROUTE = (
    (12.5, 2.2),
    (12.5, 4.6),
    (10.5, 6.0),
    (10.5, 8.5),
    (14.9, 8.5),
    (14.9, 6.4),
    (12.5, 4.6),
    (12.5, 2.2),
)
NOISY = SimConfig(
    seed=1,
    laser=LaserParams(noise_floor_m=0.03, noise_fraction=0.03),
    tracks=TrackParams(slip_walk_std=0.012, speed_noise_std_mps=0.03),
)


async def noisy_sim(settings: Settings, runtime: RobotRuntime, stack: AsyncExitStack) -> None:
    from server.devices.wiring import _start_direct

    await _start_direct(runtime, NOISY, stack)


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ThreadServer]:
    state: Path = tmp_path_factory.mktemp("loop-closure-state")
    make_users(state)
    port = free_port()
    settings = Settings(
        server=dataclasses.replace(
            ServerSettings(), port=port, state_dir=str(state), sim=True, viz3d=False, pose_source="scanmatch"
        ),
        sim=SimSettings(seed=1, feed="direct"),
    )
    app = create_app(settings, start_devices=noisy_sim)
    with serve_in_thread(app, port, "loop-closure-server") as loop:
        yield ThreadServer(f"http://127.0.0.1:{port}", port, app, loop)


async def follow_route(server: ThreadServer, runtime: RobotRuntime, stop: threading.Event) -> bool:
    """The operator: drive ROUTE at 20 Hz from the true pose; True when it was completed."""
    async with httpx.AsyncClient(base_url=server.base, headers={"Origin": server.base}) as c:
        r = await c.post("/api/login", json={"username": OPERATOR[0], "password": OPERATOR[1]})
        cookie = r.cookies[COOKIE_NAME]
    conn = await connect(
        f"ws://127.0.0.1:{server.port}/ws",
        origin=Origin(server.base),
        additional_headers={"Cookie": f"{COOKIE_NAME}={cookie}"},
    )
    ws = WsClient(conn)
    try:
        hello = await ws.wait_type("Hello", 10000)
        await ws.send({"type": "TakeLease"})
        await ws.wait_for(
            lambda c: any(m["holder_session"] == hello["session_id"] for m in c.of("LeaseState"))
        )
        assert runtime.sim is not None
        # The follower's track speeds, as the linear/angular request the supervisor turns
        # back into those track speeds (with its own tread).
        tread = SafetyConfig().tread_m
        follower = RouteFollower(
            ROUTE, NOISY.tracks.tread_m, FollowerParams(speed_mps=0.45, max_turn_radps=0.8)
        )
        seq = 1
        while not follower.done and not stop.is_set():
            reasons = (ws.last("SafetyState") or {}).get("reasons", [])
            held = not any("release the deadman" in x for x in reasons)
            left, right = follower.command(runtime.sim.true_pose())
            lin, ang = (left + right) / 2.0, (right - left) / tread
            await ws.send(
                {"type": "Drive", "seq": seq, "deadman": held, "linear_mps": lin, "angular_radps": ang}
            )
            seq += 1
            await asyncio.sleep(50 * MS)
        await ws.send(
            {"type": "Drive", "seq": seq, "deadman": False, "linear_mps": 0.0, "angular_radps": 0.0}
        )
        return follower.done
    finally:
        await conn.close()


def console_cells(page: Any) -> tuple[int, np.ndarray]:
    version, w, h, cells = page.evaluate(
        "(() => { const g = window.amr.view.grid;"
        " return [g.version, g.width, g.height, Array.from(g.cells)]; })()"
    )
    return int(version), np.asarray(cells, dtype=np.int16).reshape(h, w)


def test_a_real_loop_closure_recomposes_the_console_map(browser: Any, server: ThreadServer) -> None:
    runtime = get_state(server.app).need_runtime()
    mapper = runtime.mapper
    assert mapper.config.pose_source == "scanmatch"
    # Watch the server side: every swapped-in re-composition, with the map just before and
    # just after it (the stream's composited cells) and the version it was streamed with.
    swaps: list[dict[str, Any]] = []
    swapped = threading.Event()
    finish, streamed = mapper.finish_recompose, runtime.recomposer.on_tiles

    def finish_recompose(result: Any) -> Any:
        before = runtime.hub.stream.occupancy().copy()
        tiles = finish(result)
        swaps.append({"before": before, "after": runtime.hub.stream.occupancy().copy(), "tiles": tiles})
        return tiles

    def on_tiles(tiles: set[tuple[int, int]]) -> None:
        streamed(tiles)
        swaps[-1]["version"] = runtime.hub.stream.version
        swaps[-1]["loops"] = mapper.pose_source.slam.loops_closed  # type: ignore[attr-defined]
        swapped.set()

    def hook() -> None:
        mapper.finish_recompose = finish_recompose  # type: ignore[method-assign]
        runtime.recomposer.on_tiles = on_tiles

    server.call(hook)
    errors: list[str] = []
    page = open_console(browser, server, VIEWER, errors)
    stop = threading.Event()
    drive = asyncio.run_coroutine_threadsafe(follow_route(server, runtime, stop), server.loop)
    try:
        page.wait_for_function(
            "window.amr && window.amr.view.grid && window.amr.view.grid.cells.some((v) => v > 65)",
            timeout=WAIT_MS,
        )
        # Keep the console's latest map until the first re-composition is swapped in.
        snapshots: list[tuple[int, np.ndarray]] = []
        shots: list[tuple[int, bytes]] = []
        deadline = time.monotonic() + 240_000 * MS
        while not swapped.is_set():
            assert time.monotonic() < deadline, "no loop closure re-composed the map"
            assert not drive.done() or swapped.is_set(), f"route ended without a closure: {drive.result()}"
            snapshots = [*snapshots[-1:], console_cells(page)]
            shots = [*shots[-1:], (snapshots[-1][0], page.screenshot())]
            swapped.wait(300 * MS)
        swap = swaps[0]
        stop.set()
        assert swap["loops"] >= 1 and swap["tiles"]  # a closure of the pose graph, tiles changed
        page.wait_for_function(
            "(v) => window.amr.view.grid.version >= v", arg=swap["version"], timeout=WAIT_MS
        )
        v1, after = console_cells(page)
        SHOTS.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(SHOTS / "loop-closure-after.png"))
        v0, before = next((s for s in reversed(snapshots) if s[0] < swap["version"]), snapshots[0])
        shot = next((b for v, b in reversed(shots) if v == v0), None)
        if shot is not None:
            (SHOTS / "loop-closure-before.png").write_bytes(shot)
        assert v1 > v0 and after.shape == before.shape == swap["after"].shape
        # What the re-composition itself changed on the server (walls moved onto the
        # corrected poses), and what changed on the console between the two views.
        server_changed = swap["before"] != swap["after"]
        console_changed = before != after
        assert int(server_changed.sum()) >= 10
        overlap = (server_changed & console_changed).sum() / server_changed.sum()
        shown = (after[server_changed] == swap["after"][server_changed]).mean()
        print(
            json.dumps(
                {
                    "loops": swap["loops"],
                    "tiles": len(swap["tiles"]),
                    "server_changed_cells": int(server_changed.sum()),
                    "console_changed_there": float(overlap),
                    "console_shows_recomposed": float(shown),
                    "versions": [v0, v1],
                }
            )
        )
        # (scans after the swap change a few of those cells again)
        assert overlap > 0.5 and shown > 0.6
        assert errors == []
    finally:
        stop.set()
        drive.result(timeout=30)
        page.context.close()
