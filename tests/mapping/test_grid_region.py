"""Region writes (``mapping/grid_region.py``): bounds, whole-grid takeover, partial copy."""

from __future__ import annotations

import numpy as np
import pytest

from mapping.grid import GridConfig, OccupancyGrid

CFG = GridConfig(width_cells=256, height_cells=192, resolution_m=0.05)


def test_write_region_checks_bounds() -> None:
    g = OccupancyGrid(CFG)
    with pytest.raises(ValueError, match="does not fit"):
        g.write_region(250, 0, np.zeros((4, 8), np.float32), np.ones((4, 8), np.int32), normalised=True)


def test_a_whole_grid_region_is_taken_over_and_the_old_arrays_come_back() -> None:
    g = OccupancyGrid(CFG)
    old_lo, old_stamps = g.logodds, g.stamps
    lo = np.full((CFG.height_cells, CFG.width_cells), 0.5, np.float32)
    stamps = np.ones((CFG.height_cells, CFG.width_cells), np.int32)
    version = g.version
    replaced = g.write_region(0, 0, lo, stamps, normalised=True)
    assert replaced is not None and replaced[0] is old_lo and replaced[1] is old_stamps
    assert g.logodds is lo and g.stamps is stamps and g.version == version + 1
    # A part of the grid is copied in instead.
    assert (
        g.write_region(64, 64, np.zeros((8, 8), np.float32), np.zeros((8, 8), np.int32), normalised=True)
        is None
    )
    assert g.logodds is lo and (g.logodds[64:72, 64:72] == 0).all() and not g.known_mask()[64:72, 64:72].any()
