"""Read-out (``mapping/grid_readout.py``): occupancy values, tiles, probabilities, the known mask."""

from __future__ import annotations

import numpy as np
import pytest

from mapping.grid import GridConfig, OccupancyGrid
from mapping.types import Beams, Pose2D


def beams(angles: list[float], ranges: list[float]) -> Beams:
    n = len(angles)
    return Beams(0, np.array(angles), np.array(ranges), np.ones(n, dtype=np.bool_))


def test_occupancy_tiles_and_bounds() -> None:
    g = OccupancyGrid()
    assert (g.tiles_x, g.tiles_y) == (8, 6)
    assert g.tile_bounds(7, 5) == (448, 320, 32, 40)
    with pytest.raises(IndexError):
        g.tile_bounds(8, 0)
    g.integrate(Pose2D(0.1, 0.1, 0.0), beams([0.0, 1.0, 2.0, 3.0], [3.0, 4.0, 5.0, 6.0]))
    occ = g.occupancy()
    assert occ.dtype == np.int8 and set(np.unique(occ).tolist()) == {-1, 40, 70}
    for tc in range(g.tiles_x):
        for tr in range(g.tiles_y):
            c0, r0, w, h = g.tile_bounds(tc, tr)
            np.testing.assert_array_equal(g.tile_occupancy(tc, tr), occ[r0 : r0 + h, c0 : c0 + w])
    p = g.probability()
    assert p.dtype == np.float32 and p[occ == -1].min() == 0.5


def test_the_known_mask_is_every_cell_a_scan_touched() -> None:
    # A hit at cell 4, then a longer beam that crosses it and ends in cell 12.
    g = OccupancyGrid(
        GridConfig(width_cells=20, height_cells=20, resolution_m=0.25, origin_x_m=0.0, origin_y_m=0.0)
    )
    g.integrate(Pose2D(0.125, 0.125, 0.0), beams([0.0], [1.0]))
    g.integrate(Pose2D(0.125, 0.125, 0.0), beams([0.0], [3.0]))
    known = g.known_mask()
    assert known[0, 4] and not known[1, 4] and known.sum() == 13
    occ = g.occupancy()
    assert occ[0, 4] == round(100 * g.probability()[0, 4]) and occ[1, 4] == -1
