"""Submaps and pose graph persist with the autosave: restore, files set aside, and kill -9 of
a real ``serve --sim`` that maps with scan matching, then a restart that continues them."""

from __future__ import annotations

import asyncio
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import httpx
import numpy as np
from websockets.asyncio.client import connect
from websockets.typing import Origin

from mapping import mapfiles, submap_store
from mapping.config import RobotConfig
from mapping.errors import MapFileError
from mapping.frames import sensor_pose
from mapping.grid import GridConfig
from mapping.mapper import Mapper
from mapping.scanmatch import graph_store
from mapping.scanmatch.source import ScanMatchSource
from mapping.slam_file import SlamState, load_slam, map_crc32, save_slam
from mapping.submap_store import SubmapsState
from mapping.types import OdometryPoseSample, Pose2D
from server.control.pose_worker import PoseWorker
from server.http.auth import COOKIE_NAME
from server.maps.persistence import Autosaver
from server.maps.slam_persistence import SLAM_FILE, SlamSaver, restore_slam
from server.settings import PersistenceSettings, Settings, SimSettings
from tests.mapping.submap_world import cast
from tests.server.control.test_localization import _with_search
from tests.server.control.test_teleop import drive, release_when_ready
from tests.server.harness import OPERATOR, WsClient, make_users, running_server
from tests.util import MS, REPO_ROOT, free_port

CONFIG = RobotConfig(pose_source="scanmatch")


def mapped(steps: int = 45) -> Mapper:
    """A scan-matching mapper that moved and turned a few metres in the synthetic room
    (odometry = truth), so it holds two submaps or more."""
    mapper = Mapper(CONFIG)
    for i in range(steps):
        pose, stamp = Pose2D(-3.0 + 0.1 * i, -1.5, 0.06 * i), i * 100_000_000
        mapper.on_odometry_pose(OdometryPoseSample(stamp, pose))
        mapper.on_scan(cast(sensor_pose(pose, CONFIG.laser_mount), stamp))
    assert len(mapper.submaps.submaps) >= 2
    return mapper


async def test_autosave_and_restore_give_back_the_same_submaps_and_graph(tmp_path: Path) -> None:
    mapper = mapped()
    worker = PoseWorker(mapper, threaded=True)
    saver = SlamSaver(tmp_path / SLAM_FILE, lambda: mapper, worker)
    auto = Autosaver(
        tmp_path / "map.npz", lambda: mapper.grid, lambda: mapper.grid.version, 10.0, extra=saver.capture
    )
    try:
        assert await auto.save_now()
    finally:
        worker.close()
    saved = load_slam(tmp_path / SLAM_FILE)
    assert saver.last_state is not None and saved.equals(saver.last_state)
    assert saved.graph is not None and len(saved.graph) == len(mapper.pose_source.slam.graph)  # type: ignore[attr-defined]
    # A restart: the map from map.npz, then the submaps and graph beside it.
    grid = mapfiles.load_npz(tmp_path / "map.npz", CONFIG.grid)
    fresh = Mapper(CONFIG, grid)
    back = restore_slam(tmp_path / SLAM_FILE, fresh)
    assert back is not None and back.equals(saved)
    assert submap_store.snapshot(fresh.submaps).equals(saved.submaps)
    source = fresh.pose_source
    assert isinstance(source, ScanMatchSource)
    assert graph_store.snapshot(source.slam).equals(saved.graph)
    assert fresh.graph_owner is source.slam and fresh.submap_generation == 0
    assert not fresh._base_pending  # the map is not made a base layer under its own submaps
    # Localizing resumes that graph: the next scan's keyframe joins it.
    n = len(source.slam.graph)
    source.set_pose(Pose2D(2.0, 1.0, 0.0))
    fresh.on_scan(cast(Pose2D(0.0, 0.0, 0.0), 10_000_000_000))
    assert len(source.slam.graph) == n + 1 and source.slam.graph.edges[-1].j == n
    assert (0, n) in fresh.submaps.submaps  # a new submap on the new node, same generation


def slam_state(mapper: Mapper) -> SlamState:
    """What the autosave writes for ``mapper`` now: its map's version and CRC, its submaps
    and its scan matcher's graph."""
    return SlamState(
        mapper.grid.version,
        map_crc32(mapper.grid),
        0,
        submap_store.snapshot(mapper.submaps),
        graph_store.snapshot(mapper.pose_source.slam),  # type: ignore[attr-defined]
    )


def test_a_file_of_another_map_or_a_damaged_one_is_set_aside_and_the_map_is_the_base(tmp_path: Path) -> None:
    mapper = mapped()
    path = tmp_path / SLAM_FILE
    state = slam_state(mapper)
    for damage in ("other map", "truncated", "no map"):
        if damage == "other map":
            save_slam(path, SlamState(state.map_version, state.map_crc32 ^ 1, 0, state.submaps, state.graph))
        else:
            save_slam(path, state)
        if damage == "truncated":
            path.write_bytes(path.read_bytes()[:-100])
        fresh = Mapper(CONFIG, mapper.grid.copy())
        assert restore_slam(path, None if damage == "no map" else fresh) is None
        aside = [p for p in tmp_path.iterdir() if p.name.startswith("slam.npz.corrupt-")]
        assert len(aside) == 1 and not path.exists()
        aside[0].unlink()
        assert fresh._base_pending and not fresh.submaps.submaps  # the map loads as base
    assert restore_slam(path, Mapper(CONFIG, mapper.grid.copy())) is None  # no file: nothing


def test_with_a_graph_but_no_scanmatch_the_submaps_come_back_and_stay(tmp_path: Path) -> None:
    mapper = mapped()
    path = tmp_path / SLAM_FILE
    state = slam_state(mapper)
    save_slam(path, state)
    fresh = Mapper(RobotConfig(pose_source="fused"), mapper.grid.copy())
    assert restore_slam(path, fresh) is not None
    assert submap_store.snapshot(fresh.submaps).equals(state.submaps)
    assert fresh.graph_owner is None


def test_a_store_with_nothing_removes_a_stale_file(tmp_path: Path) -> None:
    mapper = Mapper(CONFIG)
    path = tmp_path / SLAM_FILE
    path.write_bytes(b"stale")

    async def run() -> None:
        worker = PoseWorker(mapper, threaded=False)
        write = await SlamSaver(path, lambda: mapper, worker).capture(mapper.grid.copy())
        write()

    asyncio.run(run())
    assert not path.exists()


# --- kill -9 of a real server ------------------------------------------------------------


def _serve(state: Path, config: Path, port: int) -> subprocess.Popen[bytes]:
    cmd = [sys.executable, "-m", "server", "serve", "--sim", "--pose", "scanmatch", "--config", str(config)]
    cmd += ["--port", str(port), "--state-dir", str(state)]
    return subprocess.Popen(cmd, cwd=REPO_ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


async def _wait_http(base: str, proc: subprocess.Popen[bytes]) -> None:
    deadline = time.monotonic() + 60000 * MS
    async with httpx.AsyncClient(timeout=1000 * MS) as c:
        while time.monotonic() < deadline:
            assert proc.poll() is None, "server exited"
            try:
                if (await c.get(f"{base}/api/health")).status_code == 200:
                    return
            except httpx.TransportError:
                pass
            await asyncio.sleep(50 * MS)
    raise AssertionError("server did not come up")


async def _operator(base: str, port: int) -> WsClient:
    async with httpx.AsyncClient(base_url=base, headers={"Origin": base}, timeout=5000 * MS) as c:
        r = await c.post("/api/login", json={"username": OPERATOR[0], "password": OPERATOR[1]})
        assert r.status_code == 200
        cookie = r.cookies[COOKIE_NAME]
    conn = await connect(
        f"ws://127.0.0.1:{port}/ws",
        origin=Origin(base),
        additional_headers={"Cookie": f"{COOKIE_NAME}={cookie}"},
        open_timeout=5000 * MS,
    )
    ws = WsClient(conn)
    hello = await ws.wait_type("Hello", 10000)
    await ws.send({"type": "TakeLease"})
    await ws.wait_for(
        lambda c: any(m["holder_session"] == hello["session_id"] for m in c.of("LeaseState")), 5000, "lease"
    )
    await release_when_ready(ws)
    return ws


def _pair(state: Path, name: str = SLAM_FILE) -> tuple[SlamState, bytes, bytes] | None:
    """The slam file and the map beside it when they are one save's pair, else None."""
    try:
        slam_bytes = (state / name).read_bytes()
        map_bytes = (state / "map.npz").read_bytes()
        s = load_slam(state / name)
        grid = mapfiles.load_npz(state / "map.npz", GridConfig())
    except (OSError, MapFileError):
        return None
    if s.map_version != grid.version or s.map_crc32 != map_crc32(grid):
        return None
    return s, slam_bytes, map_bytes


async def _wait_pair(state: Path, ok: object, timeout_ms: float = 60000) -> tuple[SlamState, bytes, bytes]:
    deadline = time.monotonic() + timeout_ms * MS
    while time.monotonic() < deadline:
        pair = _pair(state)
        if pair is not None and ok(pair[0]):  # type: ignore[operator]
            return pair
        await asyncio.sleep(20 * MS)
    raise AssertionError("no autosave of submaps and graph as expected")


async def test_kill_9_then_restart_continues_the_same_submaps_graph_and_map(tmp_path: Path) -> None:
    state = tmp_path / "state"
    state.mkdir()
    make_users(state)
    config = tmp_path / "amr.toml"
    # A save every second. The sim feeds the runtime directly (no ptys: on a loaded machine
    # the Modbus link times out and the supervisor stops the tracks), no 3D view.
    config.write_text(
        '[persistence]\nautosave_period_s = 1.0\n[server]\nviz3d = false\n[sim]\nfeed = "direct"\n'
    )
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    proc = _serve(state, config, port)
    try:
        await _wait_http(base, proc)
        ws = await _operator(base, port)

        # Turn on the spot: a keyframe every 10 degrees, a new submap every 10 keyframes.
        def enough(s: SlamState) -> bool:
            return s.graph is not None and len(s.graph) >= 12 and len(s.submaps.records) >= 2

        await _turn_until(ws, state, enough)
        # Mapping goes on (the robot stands, scans keep coming, saves every second): kill -9
        # at whatever instant this is.
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        await ws.close()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    # Whenever the kill landed, one of the two slam files is the map's pair, complete.
    pairs = [_pair(state, name) for name in (SLAM_FILE, "slam.prev.npz")]
    assert any(pairs), sorted(p.name for p in state.iterdir())
    saved = next(p for p in pairs if p is not None)[0]
    assert enough(saved)
    assert saved.graph is not None
    n_nodes = len(saved.graph)
    saved_map = mapfiles.load_npz(state / "map.npz", GridConfig())
    # The restart: the same app under a real uvicorn, in this process so the restored
    # objects can be compared; the global search off, so nothing maps before SetPose.
    settings = Settings(
        persistence=PersistenceSettings(autosave_period_s=1.0), sim=SimSettings(feed="direct")
    )
    async with running_server(state, settings, users=False, start_devices=_with_search(False)) as server:
        rt = server.runtime
        mapper = rt.mapper
        source = mapper.pose_source
        assert isinstance(source, ScanMatchSource)
        # The map is the autosaved map, cell for cell; the submaps and the graph are the saved
        # ones (the submaps at the graph's node poses, which may be a scan newer).
        np.testing.assert_array_equal(mapper.grid.logodds, saved_map.logodds)
        np.testing.assert_array_equal(mapper.grid.known_mask(), saved_map.known_mask())
        restored = submap_store.snapshot(mapper.submaps)
        assert restored.equals(saved.submaps) or _same_but_poses(restored, saved.submaps)
        assert graph_store.snapshot(source.slam).equals(saved.graph)
        assert mapper.submap_generation == saved.generation and not mapper._base_pending
        async with server.http() as c:
            r = await c.post("/api/login", json={"username": OPERATOR[0], "password": OPERATOR[1]})
            assert r.status_code == 200
            served = (await c.get("/api/map.npz")).content
        npz = tmp_path / "served.npz"
        npz.write_bytes(served)
        np.testing.assert_array_equal(mapfiles.load_npz(npz, GridConfig()).logodds, saved_map.logodds)
        # Localized on the map by SetPose, mapping continues in the same graph: a keyframe
        # joined to an old node, the old submaps kept cell for cell.
        ws = await server.ws(await server.login(OPERATOR))
        hello = await ws.wait_type("Hello")
        await ws.send({"type": "TakeLease"})
        await ws.wait_for(
            lambda c: any(m["holder_session"] == hello["session_id"] for m in c.of("LeaseState")),
            5000,
            "lease",
        )
        await release_when_ready(ws)
        assert not rt.localization.localized
        await ws.send({"type": "SetPose", "x_m": 0.0, "y_m": 0.0, "heading_rad": 0.0})

        # The first scan after SetPose is a keyframe joined to the nearest old node; turning
        # on in the known spot adds no more (nothing new in sight: keyframe_cover_*).
        def grown(s: SlamState) -> bool:
            return s.graph is not None and len(s.graph) > n_nodes

        after = await _turn_until(ws, state, grown)
        assert after.graph is not None and after.generation == saved.generation
        joins = [int(i) for i, j in after.graph.edge_ij if j == n_nodes]
        assert len(joins) == 1 and joins[0] < n_nodes
        old = {r.key: r for r in after.submaps.records}
        for rec in saved.submaps.records:
            assert np.array_equal(old[rec.key].logodds, rec.logodds)
            assert np.array_equal(old[rec.key].known, rec.known)
        assert any(k[0] == saved.generation and k[1] >= n_nodes for k in old)  # new submaps
        await ws.close()


async def _turn_until(ws: WsClient, state: Path, ok: Callable[[SlamState], bool]) -> SlamState:
    """Turn on the spot (20 Hz drive commands) until an autosaved pair satisfies ``ok``;
    re-arms (releases the deadman) whenever the supervisor asks for it, and resets the
    e-stop that an unclean stop (the kill) leaves latched."""
    seq = 1
    deadline = time.monotonic() + 120000 * MS
    try:
        while time.monotonic() < deadline:
            reasons = (ws.last("SafetyState") or {}).get("reasons", [])
            if "e-stop latched" in reasons and seq % 20 == 1:
                await ws.send({"type": "EStopReset"})
            held = not any("release the deadman" in r or "e-stop" in r for r in reasons)
            await ws.send(drive(seq, 0.0, 0.5 if held else 0.0, deadman=held))
            seq += 1
            pair = _pair(state)
            if pair is not None and ok(pair[0]):
                return pair[0]
            await asyncio.sleep(50 * MS)
    finally:
        await ws.send(drive(seq, 0.0, 0.0, deadman=False))
    raise AssertionError("the autosave never showed the submaps and graph expected")


def _same_but_poses(a: SubmapsState, b: SubmapsState) -> bool:
    """The same submaps, except that the restore gave them the graph's (newer) node poses."""
    return len(a.records) == len(b.records) and all(
        x.key == y.key and np.array_equal(x.logodds, y.logodds) and x.composed_pose == y.composed_pose
        for x, y in zip(a.records, b.records, strict=True)
    )


def test_a_kill_between_the_new_slam_file_and_its_map_restores_the_previous_pair(tmp_path: Path) -> None:
    mapper = mapped()
    path = tmp_path / SLAM_FILE
    pair = slam_state(mapper)
    save_slam(path, pair)
    for newer in ("ahead", "corrupt"):
        # The next save renamed the pair's file to slam.prev.npz and wrote a new slam file;
        # the kill came before the new map.
        (tmp_path / "slam.prev.npz").write_bytes(path.read_bytes())
        if newer == "ahead":
            save_slam(path, SlamState(pair.map_version + 5, 1, 0, pair.submaps, pair.graph))
        else:
            path.write_bytes(b"PK\x03\x04half")
        fresh = Mapper(CONFIG, mapper.grid.copy())
        back = restore_slam(path, fresh)
        assert back is not None and back.equals(pair)
        assert load_slam(path).equals(pair) and not (tmp_path / "slam.prev.npz").exists()
        aside = [p.name for p in tmp_path.iterdir() if ".corrupt-" in p.name]
        # A save ahead of its map is dropped; a damaged one is kept aside for a look.
        assert len(aside) == (1 if newer == "corrupt" else 0)
