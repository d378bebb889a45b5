"""``server/stream/mapstream.py``: the snapshot, merged tile frames, resume by version, tiles in bounds."""

from __future__ import annotations

import numpy as np

from server.stream import protocol_binary as pb
from tests.server.stream.test_hub import make_hub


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
