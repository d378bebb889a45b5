"""Map persistence: atomic saves, restore, corrupt files, and kill -9 of a real server."""

from __future__ import annotations

import contextlib
import io
import os
import signal
import subprocess
import sys
import time
import zipfile
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest

from mapping import mapfiles
from mapping.grid import GridConfig, OccupancyGrid
from server.http.auth import COOKIE_NAME
from server.maps.persistence import Autosaver, load_map, npz_bytes
from tests.server.harness import OPERATOR, make_users
from tests.util import MS, REPO_ROOT, free_port


def small_grid() -> OccupancyGrid:
    occ = np.full((30, 50), -1, np.int8)
    occ[3:20, 4:40] = 0
    occ[10, 4:40] = 100
    return OccupancyGrid.from_occupancy(occ, 0.1, -2.0, -1.5, GridConfig())


def test_npz_bytes_round_trip_keeps_cells_and_geometry(tmp_path: Path) -> None:
    grid = small_grid()
    (tmp_path / "map.npz").write_bytes(npz_bytes(grid))
    back = load_map(tmp_path / "map.npz", GridConfig())
    assert back is not None and (back.width, back.height, back.resolution_m) == (50, 30, 0.1)
    assert (back.origin_x_m, back.origin_y_m) == (-2.0, -1.5)
    assert np.array_equal(back.occupancy(), grid.occupancy())
    assert np.array_equal(back.logodds, grid.logodds)


async def test_autosaver_saves_changes_only(tmp_path: Path) -> None:
    grid, version = small_grid(), [1]
    saver = Autosaver(tmp_path / "map.npz", lambda: grid, lambda: version[0], 10.0)
    assert await saver.save_now()
    assert not await saver.save_now()  # unchanged: no write
    version[0] = 2
    assert await saver.save_now() and saver.saves == 2
    assert sorted(os.listdir(tmp_path)) == ["map.npz"]  # no temp file left
    saver.path = tmp_path / "missing-dir" / "map.npz"
    version[0] = 3
    assert not await saver.save_now()
    assert saver.last_error is not None and "cannot save" in saver.last_error


@pytest.mark.parametrize("payload", [b"", b"garbage", b"PK\x03\x04truncated zip"])
def test_corrupt_map_is_moved_aside_not_overwritten(tmp_path: Path, payload: bytes) -> None:
    path = tmp_path / "map.npz"
    path.write_bytes(payload)
    assert load_map(path, GridConfig()) is None
    aside = [p for p in tmp_path.iterdir() if p.name.startswith("map.npz.corrupt-")]
    assert len(aside) == 1 and aside[0].read_bytes() == payload
    assert not path.exists()


def test_foreign_npz_is_moved_aside(tmp_path: Path) -> None:
    buf = io.BytesIO()
    np.savez(buf, logodds=np.zeros((2, 2), np.float32))
    (tmp_path / "map.npz").write_bytes(buf.getvalue())
    assert load_map(tmp_path / "map.npz", GridConfig()) is None
    assert not (tmp_path / "map.npz").exists()


def test_orphan_temporaries_of_a_killed_save_are_removed_at_start(tmp_path: Path) -> None:
    grid = OccupancyGrid(GridConfig(width_cells=8, height_cells=8))
    mapfiles.save_npz(grid, tmp_path / "map.npz")
    orphans = [tmp_path / ".map.npz.0123456789ab.tmp", tmp_path / ".map.npz.ffffffffffff.tmp"]
    for o in orphans:
        o.write_bytes(b"half a save")
    other = tmp_path / ".users.json.1.tmp"  # not ours: left alone
    other.write_text("x")
    loaded = load_map(tmp_path / "map.npz", GridConfig())
    assert loaded is not None and (loaded.width, loaded.height) == (8, 8)
    assert not any(o.exists() for o in orphans) and other.exists()


def _wait_http(base: str, proc: subprocess.Popen[bytes], timeout_ms: float = 30000) -> None:
    deadline = time.monotonic() + timeout_ms * MS
    while time.monotonic() < deadline:
        assert proc.poll() is None, "server exited"
        try:
            if httpx.get(f"{base}/api/health", timeout=500 * MS).status_code == 200:
                return
        except httpx.TransportError:
            pass
        time.sleep(50 * MS)
    raise AssertionError("server did not come up")


def _serve(state: Path, config: Path, port: int) -> subprocess.Popen[bytes]:
    cmd = [sys.executable, "-m", "server", "serve", "--sim", "--config", str(config)]
    cmd += ["--port", str(port), "--state-dir", str(state)]
    return subprocess.Popen(cmd, cwd=REPO_ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


@contextlib.contextmanager
def _login(base: str) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=base, headers={"Origin": base}, timeout=5000 * MS) as c:
        r = c.post("/api/login", json={"username": OPERATOR[0], "password": OPERATOR[1]})
        assert r.status_code == 200
        assert COOKIE_NAME in c.cookies
        yield c


def test_kill_9_during_mapping_then_restart_resumes_the_autosaved_map(tmp_path: Path) -> None:
    state = tmp_path / "state"
    state.mkdir()
    make_users(state)
    config = tmp_path / "amr.toml"
    config.write_text("[persistence]\nautosave_period_s = 0.3\n")
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    # A known map with a marker far from the robot (the laser never sees it), then mapping.
    occ = np.full((200, 240), -1, np.int8)
    occ[180:190, 10:30] = 100
    proc = _serve(state, config, port)
    try:
        _wait_http(base, proc)
        with _login(base) as c:
            body = mapfiles.map_zip_bytes(OccupancyGrid.from_occupancy(occ, 0.1, -12.0, -10.0))
            r = c.post("/api/map", files={"file": ("m.zip", body)})
            assert r.status_code == 200, r.text
            uploaded_at = time.time()
            saved = state / "map.npz"
            deadline = time.monotonic() + 10000 * MS
            # After the upload the robot is not localized: the map does not change until the
            # pose is set, so one autosave (of the uploaded map) follows it.
            while not (saved.exists() and saved.stat().st_mtime > uploaded_at):
                assert time.monotonic() < deadline, "no autosave after the upload"
                time.sleep(50 * MS)
        proc.send_signal(signal.SIGKILL)  # no shutdown handler runs
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    leftovers = [p.name for p in state.iterdir() if p.name.endswith(".tmp")]
    grid = load_map(state / "map.npz", GridConfig())  # complete, never corrupt
    assert grid is not None and (grid.width, grid.height) == (240, 200)
    assert (grid.occupancy()[180:190, 10:30] >= 65).all()
    # Restart: the map comes back from the last autosave, marker included, and mapping goes on.
    proc = _serve(state, config, port)
    try:
        _wait_http(base, proc)
        with _login(base) as c:
            z = zipfile.ZipFile(io.BytesIO(c.get("/api/map.zip").content))
            assert sorted(z.namelist()) == ["keepout.pgm", "keepout.yaml", "map.pgm", "map.yaml"]
            back = mapfiles.load_zip_bytes(c.get("/api/map.zip").content).occupancy()
            assert back.shape == (200, 240)
            assert (back[180:190, 10:30] >= 65).all()
            assert c.get("/api/status").json()["devices"]["laser"]["link"] == "connected"
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)
    assert leftovers == [] or all(n.startswith(".map.npz.") for n in leftovers)
