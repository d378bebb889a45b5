"""The long-run drive's pieces: the map download it picks goals from, the /proc readers."""

from __future__ import annotations

import os

import numpy as np

from mapping.grid import OccupancyGrid
from mapping.mapfiles import pgm_yaml_bytes
from server.bench.longrun import goal_cells, parse_pgm, proc_cpu_s, proc_memory_kib


def test_parse_pgm_reads_header_comments_and_rows_top_first() -> None:
    data = b"P5\n# made by hand\n3 2\n255\n" + bytes([0, 205, 254, 254, 254, 0])
    np.testing.assert_array_equal(parse_pgm(data), [[0, 205, 254], [254, 254, 0]])


def test_goal_cells_are_free_cells_clear_of_walls_in_world_coordinates() -> None:
    # A map the server would serve: 20 x 10 cells at 0.1 m, origin (-1, 2); one free block
    # of 1.0 m x 0.6 m, the rest unknown.
    occ = np.full((10, 20), -1, dtype=np.int8)
    occ[2:8, 5:15] = 0  # row 0 is the lowest y
    grid = OccupancyGrid.from_occupancy(occ, 0.1, -1.0, 2.0)
    pgm_bytes, _ = pgm_yaml_bytes(grid)
    pgm = parse_pgm(pgm_bytes)
    cells = goal_cells(pgm, 0.1, (-1.0, 2.0), clearance_m=0.25)
    # At least 0.25 m (2.5 cells) from any non-free cell: the inner 1 row x 5 columns
    # (distance >= 3 cells from the block's edge counts the cell itself).
    assert cells.shape[0] > 0
    assert np.all((cells[:, 0] > -1.0 + 0.5 + 0.2) & (cells[:, 0] < -1.0 + 1.5 - 0.2))
    assert np.all((cells[:, 1] > 2.0 + 0.2 + 0.2) & (cells[:, 1] < 2.0 + 0.8 - 0.2))
    assert goal_cells(pgm, 0.1, (-1.0, 2.0), clearance_m=1.0).shape[0] == 0


def test_proc_readers_see_this_process() -> None:
    rss, hwm = proc_memory_kib(os.getpid())
    assert 0 < rss <= hwm
    assert proc_cpu_s(os.getpid()) > 0.0
