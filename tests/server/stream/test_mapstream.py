"""``server/stream/mapstream.py``: the snapshot, merged tile frames, resume by version, tiles in
bounds, large deltas compressed off the loop, one frame shared by equal viewers."""

from __future__ import annotations

import asyncio
import threading
from typing import Any

import numpy as np

from mapping.grid import GridConfig, OccupancyGrid
from mapping.types import Beams, Pose2D
from server.stream import protocol_binary as pb
from server.stream.mapstream import OFFLOAD_TILES, MapStream
from tests.server.stream.test_hub import make_hub
from tests.util import MS


def test_map_snapshot_then_merged_tiles_and_resume() -> None:
    hub, grid = make_hub()
    ch = hub.connect("ada", "viewer")
    ch.take_batch()
    ch.release_map()
    first = ch.take_batch()
    assert isinstance(first[0], str) and '"MapInfo"' in first[0] and first[1][0] == 1  # type: ignore[index]
    v0 = hub.stream.version
    hub.map_changed([(0, 0)])
    hub.map_changed([(1, 0), (0, 0)])  # a slow client gets one frame with both tiles
    (frame,) = ch.take_batch()

    tiles = pb.decode(frame)  # type: ignore[arg-type]
    assert isinstance(tiles, pb.MapTiles) and tiles.map_version == v0 + 2
    assert [(t.tile_col, t.tile_row) for t in tiles.tiles] == [(0, 0), (1, 0)]
    assert hub.stream.tiles_since(v0) == {(0, 0), (1, 0)}
    assert hub.stream.tiles_since(v0 + 1) == {(0, 0), (1, 0)}
    assert hub.stream.tiles_since(v0 + 2) == set()
    assert hub.stream.tiles_since(v0 + 5) is None  # from the future: snapshot
    ox, oy = grid.origin_x_m, grid.origin_y_m
    assert hub.stream.tiles_in_bounds((ox, oy, ox + 6.39, oy + 0.5)) == [(0, 0)]
    assert hub.stream.tiles_in_bounds((ox + 6.5, oy + 0.5, ox, oy)) == [(0, 0), (1, 0)]  # any corner order
    assert hub.stream.tiles_in_bounds((ox - 9, oy - 9, ox - 1, oy - 1)) == []  # off the grid
    assert np.array_equal(pb.cells_array(tiles.tiles[1].cells, 64, 64), grid.tile_occupancy(1, 0))


class _GatedGrid:
    """An ``OccupancyGrid`` whose worker-thread read of ``gate_tile`` returns only once
    ``gate`` is set, so the tile can change after the worker read it."""

    def __init__(self, grid: OccupancyGrid, gate_tile: tuple[int, int]) -> None:
        self._grid = grid
        self.gate = threading.Event()
        self.reading = threading.Event()
        self.gate_tile = gate_tile

    def __getattr__(self, name: str) -> Any:
        return getattr(self._grid, name)

    def tile_occupancy(self, tc: int, tr: int) -> np.ndarray:
        cells = self._grid.tile_occupancy(tc, tr)
        if (tc, tr) == self.gate_tile and threading.current_thread() is not threading.main_thread():
            self.reading.set()  # read: the worker now holds the old content of the tile
            assert self.gate.wait(5000 * MS)
        return cells


def _big_grid() -> OccupancyGrid:
    grid = OccupancyGrid(GridConfig(width_cells=640, height_cells=640, resolution_m=0.1, tile_size=32))
    pose = Pose2D(1.0, 2.0, 0.3)
    angles = np.linspace(-3.0, 3.0, 721)
    grid.integrate(pose, Beams(0, angles, np.full(angles.shape, 25.0), np.ones(angles.shape, bool)))
    return grid


async def test_a_large_delta_is_compressed_off_the_loop_and_a_tile_changed_meanwhile_is_fresh() -> None:
    grid = _big_grid()
    gated = _GatedGrid(grid, (10, 10))
    stream = MapStream(lambda: gated)  # type: ignore[arg-type, return-value]
    tiles = stream.all_tiles()
    assert len(tiles) >= OFFLOAD_TILES
    stream.changed(tiles)
    job = asyncio.create_task(stream.prepare_tiles(tiles))
    assert await asyncio.to_thread(gated.reading.wait, 5000 * MS)  # the worker has read (10, 10)
    # Meanwhile the loop maps on: tile (10, 10) changes and is recorded as changed.
    grid.logodds[10 * 32 : 11 * 32, 10 * 32 : 11 * 32] = 3.0
    grid._stamps[10 * 32 : 11 * 32, 10 * 32 : 11 * 32] = 1
    stream.changed([(10, 10)])
    gated.gate.set()
    await job
    assert stream.tile_batches_encoded == 1
    frame = stream.tiles_frame(tiles)
    # The same bytes as encoding every tile now, on the loop: nothing stale.
    fresh = MapStream(lambda: grid)
    fresh.version = stream.version
    assert frame == fresh.tiles_frame(tiles)
    decoded = pb.decode(frame)
    assert isinstance(decoded, pb.MapTiles)
    (changed,) = [t for t in decoded.tiles if (t.tile_col, t.tile_row) == (10, 10)]
    assert (pb.cells_array(changed.cells, 32, 32) == 95).all()


async def test_a_small_delta_is_left_to_the_sender_and_equal_viewers_share_one_frame() -> None:
    grid = _big_grid()
    stream = MapStream(lambda: grid)
    few = [(0, 0), (1, 0), (2, 3)]
    stream.changed(few)
    await stream.prepare_tiles(few)
    assert stream.tile_batches_encoded == 0
    a = stream.tiles_frame(few)
    assert stream.tiles_frame(list(reversed(few))) is a  # the same version and tiles
    stream.changed([(1, 0)])
    b = stream.tiles_frame(few)
    assert b is not a and b[4:12] != a[4:12]  # a new version
