"""Localize before mapping into a known map: the search on its own, then the live server.

The server tests run ``serve --sim`` under a real uvicorn with real websocket clients, on a
state dir that holds a saved map of the sim world (``server.bench.localize.survey_map``:
the default route's map) and a saved pose, as a restart finds it.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import AsyncIterator
from contextlib import AsyncExitStack
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mapping.mapfiles import map_zip_bytes, save_npz
from mapping.scanmatch.global_search import BranchAndBoundGrid
from mapping.types import Pose2D
from server.bench.localize import search_points, sim_config, survey_map
from server.control.localization import LocalizationConfig, search_pose
from server.control.runtime import RobotRuntime
from server.http.auth import COOKIE_NAME
from server.maps.persistence import MAP_FILE, POSE_FILE, load_pose, save_pose
from server.settings import Settings
from server.stream import protocol as p
from sim.sensors import LaserParams, SimLaser
from sim.world import World, box_world, corridor_office_world
from tests.server.control.test_teleop import holder
from tests.server.harness import OPERATOR, VIEWER, Running, WsClient, running_server

#: A start in the office whose scan fits nowhere else (from the corridor's start pose the
#: scan sees two parallel walls and fits anywhere along them: the search refuses it).
OFFICE = Pose2D(14.5, 7.9, 0.4)


def _bb(grid: Any) -> BranchAndBoundGrid:
    return BranchAndBoundGrid(
        grid.logodds, grid.resolution_m, (grid.origin_x_m, grid.origin_y_m), kind="log_odds"
    )


def _close(a: Pose2D, b: Pose2D, xy_m: float = 0.3, theta_rad: float = math.radians(5.0)) -> bool:
    d = math.atan2(math.sin(a.theta_rad - b.theta_rad), math.cos(a.theta_rad - b.theta_rad))
    return math.hypot(a.x_m - b.x_m, a.y_m - b.y_m) <= xy_m and abs(d) <= theta_rad


@pytest.fixture(scope="module")
def sim_map() -> Any:
    return survey_map(corridor_office_world(), sim_config(), np.random.default_rng(7))


# ------------------------------------------------------------------ the search


def test_search_finds_a_known_start_on_the_whole_sim_map(sim_map: Any) -> None:
    world = corridor_office_world()
    config, cfg = sim_config(), LocalizationConfig()
    laser = SimLaser(world, LaserParams(), np.random.default_rng(1))
    truth = OFFICE
    out = search_pose(_bb(sim_map), search_points(laser, truth, config, cfg), None, cfg)
    assert out.pose is not None, out.message
    assert _close(out.pose, truth), (out.pose, truth)
    assert out.uniqueness is not None and out.uniqueness >= 1.0 - cfg.max_runner_up_fraction


def test_first_guess_is_tried_first_and_used(sim_map: Any) -> None:
    world = corridor_office_world()
    config, cfg = sim_config(), LocalizationConfig()
    laser = SimLaser(world, LaserParams(), np.random.default_rng(2))
    truth = OFFICE
    guess = Pose2D(14.1, 8.2, 0.5)
    out = search_pose(_bb(sim_map), search_points(laser, truth, config, cfg), guess, cfg)
    assert out.pose is not None and out.message.startswith("near the first guess"), out.message
    assert _close(out.pose, truth)


def _two_rooms() -> World:
    """Two identical empty rooms side by side: every scan in one fits the other as well."""
    a = box_world(4.0, 3.0)
    occupied = np.concatenate([a.occupied, a.occupied], axis=1)
    return dataclasses.replace(a, occupied=occupied, name="two-rooms")


def test_a_scan_that_fits_two_places_is_refused() -> None:
    world = _two_rooms()
    config, cfg = sim_config(), LocalizationConfig()
    grid_cfg = dataclasses.replace(config.grid, width_cells=100, height_cells=60, resolution_m=0.1)
    config = dataclasses.replace(config, grid=grid_cfg)
    laser = SimLaser(world, LaserParams(), np.random.default_rng(3))
    from mapping.frames import sensor_pose
    from mapping.grid import OccupancyGrid
    from server.bench.localize import scan_at

    grid = OccupancyGrid(dataclasses.replace(grid_cfg, origin_x_m=0.0, origin_y_m=0.0))
    for x in (1.0, 2.0, 3.0, 5.0, 6.0, 7.0):
        for k in range(4):
            pose = Pose2D(x, 1.5, k * math.pi / 2)
            grid.integrate(sensor_pose(pose, config.laser_mount), scan_at(laser, pose, config))
    truth = Pose2D(1.5, 1.2, 0.3)
    pts = search_points(laser, truth, config, cfg)
    out = search_pose(_bb(grid), pts, None, cfg)
    assert out.pose is None and "not unique" in out.message, out.message
    # The same scan with a first guess in the right room: accepted there (the window holds one room).
    near = search_pose(_bb(grid), pts, Pose2D(1.8, 1.4, 0.2), dataclasses.replace(cfg, guess_window_m=0.8))
    assert near.pose is not None and _close(near.pose, truth), near.message


def test_saved_pose_round_trip_and_bad_files(tmp_path: Path) -> None:
    path = tmp_path / POSE_FILE
    assert load_pose(path) is None
    save_pose(path, Pose2D(1.5, -2.0, 0.25))
    assert load_pose(path) == Pose2D(1.5, -2.0, 0.25)
    for bad in (
        b"{",
        b"[]",
        b'{"x_m": 1}',
        b'{"x_m": "a", "y_m": 0, "heading_rad": 0}',
        b'{"x_m": 1e999, "y_m": 0, "heading_rad": 0}',
    ):
        path.write_bytes(bad)
        assert load_pose(path) is None, bad


# ------------------------------------------------------------------ the live server


def _with_search(enabled: bool, robot_at: Pose2D | None = None) -> Any:
    """Start the sim devices with the search on or off (and the sim robot carried to
    ``robot_at`` while the server was off)."""

    async def start(settings: Settings, runtime: RobotRuntime, stack: AsyncExitStack) -> None:
        loc = runtime.localization
        loc.config = dataclasses.replace(loc.config, auto_search=enabled)
        from server.devices.wiring import start_devices

        await start_devices(settings, runtime, stack)
        if robot_at is not None:
            assert runtime.sim is not None
            runtime.sim.simulation.robot.pose = robot_at

    return start


def _saved_state(state: Path, grid: Any, pose: Pose2D | None) -> None:
    state.mkdir(parents=True)
    save_npz(grid, state / MAP_FILE)
    if pose is not None:
        save_pose(state / POSE_FILE, pose)


async def _localization(ws: WsClient, pred: Any, what: str) -> dict[str, Any]:
    found: dict[str, Any] = await ws.wait_for(
        lambda c: next((m for m in reversed(c.of("Localization")) if pred(m)), None), 30000, what
    )
    return found


@pytest.fixture
async def restarted(tmp_path: Path, sim_map: Any) -> AsyncIterator[Running]:
    """A restart on a saved map of the sim world, the search off (only SetPose localizes)."""
    state = tmp_path / "state"
    _saved_state(state, sim_map, Pose2D(3.0, 2.0, 0.1))
    async with running_server(state, start_devices=_with_search(False)) as running:
        yield running


async def test_after_a_restart_scans_flow_but_are_not_mapped_until_set_pose(restarted: Running) -> None:
    server = restarted
    rt = server.runtime
    grid_before = rt.mapper.grid.logodds.copy()
    viewer = await server.ws(await server.login(VIEWER))
    loc = await _localization(viewer, lambda m: True, "Localization")
    assert loc["localized"] is False and loc["source"] is None
    assert loc["first_guess"] == {"x_m": 3.0, "y_m": 2.0, "heading_rad": 0.1}
    mark = len(viewer.received)
    await viewer.wait_for(
        lambda c: len([m for _, m in c.received[mark:] if m["type"] == "Scan"]) >= 5, 10000, "scans"
    )
    assert rt.scans_integrated == 0
    assert np.array_equal(rt.mapper.grid.logodds, grid_before)
    assert not viewer.of("MapTiles")
    # Who may set the pose: a viewer never, an operator only with the lease; bad poses refused.
    await viewer.send({"type": "SetPose", "x_m": 2.0, "y_m": 2.2, "heading_rad": 0.0})
    err = await viewer.wait_type("Error")
    assert err["msg_type"] == "SetPose" and "viewers cannot send SetPose" in err["reason"]
    op = await server.ws(await server.login(OPERATOR))
    await op.wait_type("Hello")
    await op.send({"type": "SetPose", "x_m": 2.0, "y_m": 2.2, "heading_rad": 0.0})
    assert "take the control lease first" in (await op.wait_type("Error"))["reason"]
    await op.close()
    olga = await holder(server)
    for bad, reason in (
        ({"x_m": 500.0, "y_m": 2.2, "heading_rad": 0.0}, "outside the map"),
        ({"x_m": 2.0, "y_m": 2.2}, "missing field 'heading_rad'"),
        ({"x_m": 2.0, "y_m": "2", "heading_rad": 0.0}, "y_m: expected a number"),
        ({"x_m": 2.0, "y_m": 2.2, "heading_rad": 0.0, "z_m": 1}, "unknown field"),
    ):
        n = len(olga.of("Error"))
        await olga.send({"type": "SetPose", **bad})
        got = await olga.wait_for(lambda c, n=n: c.of("Error")[n:], 3000, "Error")
        assert reason in got[0]["reason"], (bad, got[0])
    assert rt.scans_integrated == 0 and not rt.localization.localized
    # The holder sets the pose where the sim robot stands: localized, and scans map again.
    await olga.send(p.client_to_dict(p.SetPose(2.0, 2.2, 0.0)))
    loc = await _localization(viewer, lambda m: m["localized"], "localized")
    assert loc["source"] == "operator"
    # (a generous timeout: the first scan match may compile its kernels on a loaded machine)
    await viewer.wait_for(lambda c: rt.scans_integrated >= 5, 30000, "scans integrated")
    assert _close(rt.pose, Pose2D(2.0, 2.2, 0.0), 0.5, math.radians(10.0)), rt.pose
    await olga.close()
    await viewer.close()


async def test_global_search_localizes_the_sim_robot_after_a_restart(tmp_path: Path, sim_map: Any) -> None:
    state = tmp_path / "state"
    _saved_state(state, sim_map, None)  # no first guess: the whole map is searched
    async with running_server(state, start_devices=_with_search(True, OFFICE)) as server:
        viewer = await server.ws(await server.login(VIEWER))
        loc = await _localization(viewer, lambda m: m["localized"], "localized by the search")
        assert loc["source"] == "search" and loc["last_score"] >= 0.5, loc
        rt = server.runtime
        truth = rt.sim.true_pose()  # type: ignore[union-attr]
        await viewer.wait_for(lambda c: rt.scans_integrated >= 3, 30000, "scans integrated")
        assert _close(rt.pose, truth, 0.3, math.radians(5.0)), (rt.pose, truth)
        await viewer.close()


async def test_a_map_upload_makes_the_robot_not_localized(server: Running) -> None:
    viewer = await server.ws(await server.login(VIEWER))
    first = await _localization(viewer, lambda m: True, "Localization")
    assert first["localized"] is True and first["source"] == "start"  # a fresh map: nothing to find
    occ = np.full((40, 60), -1, np.int8)
    occ[5, 5:55] = 100
    from mapping.grid import OccupancyGrid

    body = map_zip_bytes(OccupancyGrid.from_occupancy(occ, 0.1, -3.0, -2.0))
    async with server.http(cookies={COOKIE_NAME: await server.login(OPERATOR)}) as c:
        r = await c.post("/api/map", files={"file": ("office.zip", body, "application/zip")})
        assert r.status_code == 200, r.text
    loc = await _localization(viewer, lambda m: not m["localized"], "not localized")
    assert loc["first_guess"] is None and "map was loaded" in loc["message"]
    await viewer.close()


async def test_autosave_keeps_the_pose_and_not_while_unlocalized(restarted: Running) -> None:
    server = restarted
    rt = server.runtime
    pose_file = server.state_dir / POSE_FILE
    assert json.loads(pose_file.read_text())["x_m"] == 3.0
    from server.app_state import get_state

    autosaver = get_state(server.app).autosaver
    assert autosaver is not None
    await autosaver.save_now()  # not localized: the saved first guess is kept
    assert load_pose(pose_file) == Pose2D(3.0, 2.0, 0.1)
    olga = await holder(server)
    await olga.send(p.client_to_dict(p.SetPose(2.0, 2.2, 0.0)))
    await olga.wait_for(lambda c: rt.scans_integrated >= 2, 30000, "scans integrated")
    assert await autosaver.save_now()
    saved = load_pose(pose_file)
    assert saved is not None and _close(saved, Pose2D(2.0, 2.2, 0.0), 0.5, math.radians(10.0)), saved
    await olga.close()


async def test_a_map_too_large_for_the_search_asks_for_the_pose_and_searches_nothing(server: Running) -> None:
    loc_ = server.runtime.localization
    loc_.config = dataclasses.replace(loc_.config, max_search_cells=1000)  # the 60 x 40 map below is over it
    viewer = await server.ws(await server.login(VIEWER))
    await _localization(viewer, lambda m: True, "Localization")
    occ = np.full((40, 60), -1, np.int8)
    occ[5, 5:55] = 100
    from mapping.grid import OccupancyGrid

    body = map_zip_bytes(OccupancyGrid.from_occupancy(occ, 0.1, -3.0, -2.0))
    async with server.http(cookies={COOKIE_NAME: await server.login(OPERATOR)}) as c:
        r = await c.post("/api/map", files={"file": ("office.zip", body, "application/zip")})
        assert r.status_code == 200, r.text
    loc = await _localization(viewer, lambda m: "too large for a global search" in m["message"], "too large")
    assert loc["localized"] is False
    assert loc_.attempts == 0  # no copy of the map, no bound grids: only SetPose localizes here
    await viewer.close()
