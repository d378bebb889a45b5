"""OccupancyGrid: coordinates, the ray walk, the update rules, change tracking, growth."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from collections import deque

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mapping.grid import ChangeSet, GridConfig, OccupancyGrid, logit
from mapping.types import Beams, Pose2D
from tests.util import REPO_ROOT

L_HIT = np.float32(logit(0.7))
L_MISS = np.float32(logit(0.4))

# Dyadic resolutions keep the edge arithmetic exact, so half-open bounds can be tested exactly.
resolutions = st.sampled_from([0.03125, 0.0625, 0.125, 0.25, 0.5])


def small_grid(width: int = 40, height: int = 30, res: float = 0.25, **kw: object) -> OccupancyGrid:
    return OccupancyGrid(GridConfig(width_cells=width, height_cells=height, resolution_m=res, **kw))  # type: ignore[arg-type]


def beams(angles: list[float], ranges: list[float], hits: list[bool] | None = None) -> Beams:
    n = len(angles)
    return Beams(
        0,
        np.array(angles, dtype=np.float64),
        np.array(ranges, dtype=np.float64),
        np.array(hits if hits is not None else [True] * n, dtype=np.bool_),
    )


def seg_dist_cells(
    grid: OccupancyGrid, col: int, row: int, p0: tuple[float, float], p1: tuple[float, float]
) -> float:
    """Distance (in cells) from a cell centre to the segment p0-p1 (world metres)."""
    cx, cy = grid.cell_to_world(col, row)
    ax, ay = p0
    bx, by = p1
    vx, vy = bx - ax, by - ay
    L2 = vx * vx + vy * vy
    t = 0.0 if L2 == 0 else max(0.0, min(1.0, ((cx - ax) * vx + (cy - ay) * vy) / L2))
    return math.hypot(cx - (ax + t * vx), cy - (ay + t * vy)) / grid.resolution_m


# --- coordinates ---------------------------------------------------------------------------


def test_default_grid_is_the_papers_centred_on_the_origin() -> None:
    g = OccupancyGrid()
    assert (g.width, g.height, g.resolution_m, g.tile_size) == (480, 360, 0.2, 64)
    assert g.logodds.shape == (360, 480) and g.logodds.dtype == np.float32
    assert (g.origin_x_m, g.origin_y_m) == pytest.approx((-48.0, -36.0))
    assert g.world_to_cell(0.0, 0.0) == (240, 180)
    assert (g.occupancy() == -1).all()


@given(
    res=resolutions,
    ox_tiles=st.integers(-200, 200),
    oy_tiles=st.integers(-200, 200),
    width=st.integers(1, 300),
    height=st.integers(1, 300),
    data=st.data(),
)
def test_world_cell_round_trip_and_half_open_edges(
    res: float, ox_tiles: int, oy_tiles: int, width: int, height: int, data: st.DataObject
) -> None:
    ox, oy = ox_tiles * res, oy_tiles * res
    g = OccupancyGrid(
        GridConfig(width_cells=width, height_cells=height, resolution_m=res, origin_x_m=ox, origin_y_m=oy)
    )
    col = data.draw(st.integers(0, width - 1))
    row = data.draw(st.integers(0, height - 1))
    assert g.world_to_cell(*g.cell_to_world(col, row)) == (col, row)
    # The lower-left corner belongs to the cell, the upper/right edge to the next one.
    assert g.world_to_cell(ox + col * res, oy + row * res) == (col, row)
    assert g.world_to_cell(ox + width * res, oy) is None
    assert g.world_to_cell(ox, oy + height * res) is None
    assert g.world_to_cell(math.nextafter(ox, -math.inf), oy) is None
    assert g.world_to_cell(ox, math.nextafter(oy, -math.inf)) is None
    assert g.world_to_cell(ox + (width - 1e-6) * res, oy) == (width - 1, 0)


@given(x=st.floats(-60, 60), y=st.floats(-60, 60))
def test_world_to_cell_agrees_with_cell_bounds(x: float, y: float) -> None:
    g = OccupancyGrid(
        GridConfig(width_cells=100, height_cells=70, resolution_m=0.3, origin_x_m=-17.3, origin_y_m=-9.1)
    )
    cell = g.world_to_cell(x, y)
    inside = -17.3 <= x < -17.3 + 30.0 and -9.1 <= y < -9.1 + 21.0
    eps = 1e-9
    if cell is None:
        assert not inside or min(abs(x + 17.3 - 30.0), abs(y + 9.1 - 21.0)) < eps
        return
    c, r = cell
    assert 0 <= c < 100 and 0 <= r < 70
    assert -17.3 + c * 0.3 - eps <= x < -17.3 + (c + 1) * 0.3 + eps
    assert -9.1 + r * 0.3 - eps <= y < -9.1 + (r + 1) * 0.3 + eps


# --- the ray walk ----------------------------------------------------------------------------


@settings(max_examples=150, deadline=None)
@given(
    sx=st.floats(0.01, 9.99),
    sy=st.floats(0.01, 7.49),
    theta=st.floats(-math.pi, math.pi),
    angle=st.floats(-2.1, 2.1),
    rng=st.floats(0.0, 12.0),
)
def test_ray_cells_form_a_connected_path_from_sensor_to_hit(
    sx: float, sy: float, theta: float, angle: float, rng: float
) -> None:
    g = small_grid(40, 30, 0.25, origin_x_m=0.0, origin_y_m=0.0)
    ex, ey = sx + rng * math.cos(theta + angle), sy + rng * math.sin(theta + angle)
    end = g.world_to_cell(ex, ey)
    start = g.world_to_cell(sx, sy)
    assert start is not None
    change = g.integrate(Pose2D(sx, sy, theta), beams([angle], [rng]))
    known = g.known_mask()
    cells = {(int(c), int(r)) for r, c in zip(*np.nonzero(known), strict=True)}
    assert start in cells
    # 8-connected flood fill from the sensor's cell over the updated cells reaches them all.
    seen = {start}
    todo = deque([start])
    while todo:
        c, r = todo.popleft()
        for dc in (-1, 0, 1):
            for dr in (-1, 0, 1):
                nb = (c + dc, r + dr)
                if nb in cells and nb not in seen:
                    seen.add(nb)
                    todo.append(nb)
    assert seen == cells
    # Every updated cell lies along the beam.
    for c, r in cells:
        assert seg_dist_cells(g, c, r, (sx, sy), (ex, ey)) <= 1.25
    if end is not None:
        assert g.logodds[end[1], end[0]] == L_HIT
        assert change.dropped_points == 0
        assert (g.logodds[known] < 0).sum() == len(cells) - 1
    else:
        assert change.dropped_points == 1
        assert (g.logodds[known] == L_MISS).all()
        # The free part of the ray inside the map is still walked, out to the edge.
        edge_cells = [c for c in cells if c[0] in (0, 39) or c[1] in (0, 29)]
        assert edge_cells


scan_strategy = st.lists(
    st.tuples(st.floats(-math.pi, math.pi), st.floats(0.0, 9.0), st.booleans()), min_size=0, max_size=60
)


@settings(max_examples=120, deadline=None)
@given(
    sx=st.floats(-2.0, 12.0),
    sy=st.floats(-2.0, 9.5),
    theta=st.floats(-math.pi, math.pi),
    scan=scan_strategy,
)
def test_scan_touches_only_cells_on_its_rays_once_with_hits_first(
    sx: float, sy: float, theta: float, scan: list[tuple[float, float, bool]]
) -> None:
    g = small_grid(40, 30, 0.25, origin_x_m=0.0, origin_y_m=0.0)
    b = beams([a for a, _, _ in scan], [r for _, r, _ in scan], [h for _, _, h in scan])
    before = g.logodds.copy()
    change = g.integrate(Pose2D(sx, sy, theta), b)
    known = g.known_mask()
    # Untouched cells keep their exact prior.
    assert (g.logodds[~known] == before[~known]).all()
    assert (g.logodds != before).sum() == known.sum()
    # Every cell received exactly one update: a hit or a pass-through, never both, never two.
    assert np.isin(g.logodds[known], [L_HIT, L_MISS]).all()
    segments = [
        ((sx, sy), (sx + r * math.cos(theta + a), sy + r * math.sin(theta + a)), h) for a, r, h in scan
    ]
    expected_dropped = 0
    for _p0, p1, h in segments:
        end = g.world_to_cell(*p1)
        if h and end is None:
            expected_dropped += 1
        if h and end is not None:
            # Hits beat pass-throughs: a hit cell is occupied even if another ray crossed it.
            assert g.logodds[end[1], end[0]] == L_HIT
    assert change.dropped_points == expected_dropped
    rows, cols = np.nonzero(known)
    for r, c in zip(rows.tolist(), cols.tolist(), strict=True):
        assert min(seg_dist_cells(g, c, r, p0, p1) for p0, p1, _ in segments) <= 1.25
    # The change set names exactly the tiles holding changed cells.
    tiles = {(c // g.tile_size, r // g.tile_size) for r, c in zip(rows.tolist(), cols.tolist(), strict=True)}
    assert change.tiles == frozenset(tiles)
    assert change.version == (1 if tiles else 0)


def test_hit_beats_pass_through_whatever_the_beam_order() -> None:
    for order in ([1.0, 2.0], [2.0, 1.0]):
        g = small_grid(40, 30, 0.25, origin_x_m=0.0, origin_y_m=0.0)
        g.integrate(Pose2D(0.125, 0.125, 0.0), beams([0.0, 0.0], order))
        near, far = g.world_to_cell(1.125, 0.125), g.world_to_cell(2.125, 0.125)
        assert near == (4, 0) and far == (8, 0)
        assert g.logodds[0, 4] == L_HIT and g.logodds[0, 8] == L_HIT
        assert (g.logodds[0, 0:4] == L_MISS).all() and (g.logodds[0, 5:8] == L_MISS).all()
        assert g.logodds[0, 9] == 0.0


def test_a_free_ray_clears_the_cells_before_its_end_cell_and_leaves_that_one_alone() -> None:
    g = small_grid(40, 30, 0.25, origin_x_m=0.0, origin_y_m=0.0)
    change = g.integrate(Pose2D(0.125, 0.125, 0.0), beams([0.0], [2.0], [False]))
    assert (g.logodds[0, 0:8] == L_MISS).all()
    assert g.logodds[0, 8] == 0.0 and not g.known_mask()[0, 8]  # the ray ends in cell 8
    assert g.known_mask().sum() == 8 and change.dropped_points == 0
    # A free ray that ends outside the map is walked out to the map's edge.
    g.integrate(Pose2D(0.125, 0.375, 0.0), beams([0.0], [20.0], [False]))
    assert (g.logodds[1, :] == L_MISS).all()


def test_a_far_echo_never_clears_the_wall_it_came_from() -> None:
    # A wall at x = 5.1 m (cell 20 at 0.25 m): seen as a hit at 3 m, then as free rays that
    # end on it from 4.5 m (a reading beyond d_th, see mapping.preprocess), many times over.
    g = small_grid(40, 30, 0.25, origin_x_m=0.0, origin_y_m=0.0)
    g.integrate(Pose2D(2.1, 0.125, 0.0), beams([0.0], [3.0]))
    for _ in range(10):
        g.integrate(Pose2D(0.6, 0.125, 0.0), beams([0.0], [4.5], [False]))
    assert g.logodds[0, 20] == L_HIT
    assert (g.logodds[0, 3:20] < 0).all() and not g.known_mask()[0, 21:].any()


def test_repeated_beams_update_each_cell_once_per_scan_and_accumulate_across_scans() -> None:
    g = small_grid(40, 30, 0.25, origin_x_m=0.0, origin_y_m=0.0)
    b = beams([0.0] * 50, [2.0] * 50)
    g.integrate(Pose2D(0.125, 0.125, 0.0), b)
    assert g.logodds[0, 8] == L_HIT and g.logodds[0, 3] == L_MISS
    g.integrate(Pose2D(0.125, 0.125, 0.0), b)
    assert g.logodds[0, 8] == pytest.approx(2 * L_HIT) and g.logodds[0, 3] == pytest.approx(2 * L_MISS)


def test_log_odds_are_clamped() -> None:
    g = small_grid(40, 30, 0.25, origin_x_m=0.0, origin_y_m=0.0)
    for _ in range(30):
        g.integrate(Pose2D(0.125, 0.125, 0.0), beams([0.0], [2.0]))
    assert g.logodds[0, 8] == pytest.approx(logit(0.97))
    assert g.logodds[0, 3] == pytest.approx(logit(0.03))
    assert g.occupancy()[0, 8] == 97 and g.occupancy()[0, 3] == 3


def test_distance_fade_weakens_far_updates() -> None:
    g = small_grid(80, 30, 0.25, origin_x_m=0.0, origin_y_m=0.0, distance_fade_m=2.0)
    g.integrate(Pose2D(0.125, 0.125, 0.0), beams([0.0, math.pi / 2], [6.0, 1.0]))
    far_hit, near_hit = g.logodds[0, 24], g.logodds[4, 0]
    assert near_hit == pytest.approx(L_HIT / 1.5, rel=1e-6)
    assert far_hit == pytest.approx(L_HIT / 4.0, rel=1e-6)
    # Pass-throughs fade with their own distance from the laser.
    assert abs(g.logodds[0, 20]) < abs(g.logodds[0, 2]) < abs(L_MISS)


def test_sensor_outside_the_map_still_maps_what_its_rays_cross() -> None:
    g = small_grid(40, 30, 0.25, origin_x_m=0.0, origin_y_m=0.0)
    change = g.integrate(Pose2D(-3.0, 0.125, 0.0), beams([0.0, math.pi], [5.0, 1.0]))
    assert change.dropped_points == 1  # the beam pointing away
    assert (g.logodds[0, 0:8] == L_MISS).all() and g.logodds[0, 8] == L_HIT
    assert g.known_mask().sum() == 9


def test_dropped_points_accumulate_and_empty_scans_change_nothing() -> None:
    g = small_grid(40, 30, 0.25, origin_x_m=0.0, origin_y_m=0.0)
    c1 = g.integrate(Pose2D(5.0, 3.0, 0.0), beams([0.0, 0.1, 3.0], [20.0, 30.0, 1.0]))
    c2 = g.integrate(Pose2D(5.0, 3.0, 0.0), beams([1.0], [50.0]))
    assert (c1.dropped_points, c2.dropped_points, g.dropped_points) == (2, 1, 3)
    assert (c1.version, c2.version) == (1, 2)
    c3 = g.integrate(Pose2D(5.0, 3.0, 0.0), beams([], []))
    assert c3 == ChangeSet(2, frozenset(), 0, False)


def test_scan_counter_renumbering_keeps_the_rules() -> None:
    g = small_grid(40, 30, 0.25, origin_x_m=0.0, origin_y_m=0.0, p_clamp_min=1e-4, p_clamp_max=1 - 1e-4)
    g.integrate(Pose2D(0.125, 0.125, 0.0), beams([0.0], [2.0]))
    g._scan_id = (2**31 - 1) // 2 - 2  # force the wrap within two scans
    for _ in range(3):
        g.integrate(Pose2D(0.125, 0.125, 0.0), beams([0.0, 0.0], [2.0, 3.0]))
    assert g._scan_id < 10
    assert g.logodds[0, 8] == pytest.approx(4 * L_HIT)
    assert g.logodds[0, 3] == pytest.approx(4 * L_MISS)
    assert g.logodds[0, 12] == pytest.approx(3 * L_HIT)
    assert g.known_mask()[0, 8] and not g.known_mask()[5, 5]


# --- growth ----------------------------------------------------------------------------------


@settings(max_examples=40, deadline=None)
@given(
    steps=st.lists(
        st.tuples(
            # Poses on a lattice off the cell edges, ranges 0 or >= 1 mm: both grids then do the
            # same arithmetic up to an exact integer offset. (A ray ending within one ulp of a
            # cell edge may legitimately fall on either side in grids of different extent.)
            st.integers(-400, 400).map(lambda v: v / 64 + 1 / 256),
            st.integers(-400, 400).map(lambda v: v / 64 + 1 / 256),
            st.floats(-math.pi, math.pi),
            st.lists(
                st.tuples(
                    st.floats(-math.pi, math.pi),
                    st.one_of(st.just(0.0), st.floats(0.001, 9.0)),
                    st.booleans(),
                ),
                max_size=60,
            ),
        ),
        min_size=1,
        max_size=6,
    )
)
def test_growth_keeps_all_data_like_one_big_fixed_grid(
    steps: list[tuple[float, float, float, list[tuple[float, float, bool]]]],
) -> None:
    ts, res = 16, 0.25
    small = small_grid(20, 12, res, origin_x_m=0.0, origin_y_m=0.0, tile_size=ts, growth="grow")
    k = 8  # the big grid's origin is k tiles down-left: the same cell lattice
    big = small_grid(
        20 + 2 * k * ts, 12 + 2 * k * ts, res, origin_x_m=-k * ts * res, origin_y_m=-k * ts * res
    )
    grew_any = False
    for x, y, th, scan in steps:
        b = beams([a for a, _, _ in scan], [r for _, r, _ in scan], [h for _, _, h in scan])
        version = small.version
        change = small.integrate(Pose2D(x, y, th), b)
        big.integrate(Pose2D(x, y, th), b)
        assert change.dropped_points == 0
        if change.grew:
            grew_any = True
            assert change.version > version
        off_c = round((small.origin_x_m - big.origin_x_m) / res)
        off_r = round((small.origin_y_m - big.origin_y_m) / res)
        assert off_c % ts == 0 and off_r % ts == 0  # grows in whole tiles
        assert small.width >= 20 and small.height >= 12
        window = big.logodds[off_r : off_r + small.height, off_c : off_c + small.width]
        np.testing.assert_array_equal(small.logodds, window)
        assert small.known_mask().sum() == big.known_mask().sum()
    fresh = small_grid(20, 12, res, origin_x_m=0.0, origin_y_m=0.0)
    outside = any(fresh.world_to_cell(x, y) is None for x, y, _, scan in steps if scan)
    assert grew_any or not outside


def test_growth_adds_whole_tiles_where_needed_and_keeps_old_cells() -> None:
    g = small_grid(20, 12, 0.25, origin_x_m=0.0, origin_y_m=0.0, tile_size=16, growth="grow")
    g.integrate(Pose2D(0.5, 0.5, 0.0), beams([0.0], [2.0]))
    before = {(c, r): g.logodds[r, c] for r, c in zip(*np.nonzero(g.known_mask()), strict=True)}
    worlds = {cell: g.cell_to_world(*cell) for cell in before}
    change = g.integrate(Pose2D(0.5, 0.5, 0.0), beams([math.atan2(9.5, -3.5)], [math.hypot(9.5, 3.5)]))
    assert change.grew and change.dropped_points == 0 and change.version == 2
    assert (g.origin_x_m, g.origin_y_m, g.width, g.height) == (-4.0, 0.0, 36, 44)
    assert (g.tiles_x, g.tiles_y) == (3, 3)
    for cell, value in before.items():
        new = g.world_to_cell(*worlds[cell])
        assert new == (cell[0] + 16, cell[1])
        if new != g.world_to_cell(0.5, 0.5):
            assert g.logodds[new[1], new[0]] == value
    hit = g.world_to_cell(-3.0, 10.0)
    assert hit is not None and g.logodds[hit[1], hit[0]] == L_HIT


def test_growth_stops_at_max_cells_and_counts_the_rest() -> None:
    g = small_grid(16, 16, 0.25, origin_x_m=0.0, origin_y_m=0.0, tile_size=16, growth="grow", max_cells=1024)
    change = g.integrate(Pose2D(1.0, 1.0, 0.0), beams([0.0], [100.0]))
    assert not change.grew and change.dropped_points == 1 and (g.width, g.height) == (16, 16)
    change = g.integrate(Pose2D(1.0, 1.0, 0.0), beams([0.0], [5.0]))
    assert change.grew and (g.width, g.height) == (32, 16) and change.dropped_points == 0


# --- read-out and construction -----------------------------------------------------------------


def test_copy_is_independent() -> None:
    g = small_grid(origin_x_m=0.0, origin_y_m=0.0)
    g.integrate(Pose2D(5.0, 3.0, 0.0), beams([0.0], [2.0]))
    c = g.copy()
    g.integrate(Pose2D(5.0, 3.0, 0.0), beams([1.0], [2.0]))
    assert c.version == 1 and g.version == 2
    assert c.known_mask().sum() < g.known_mask().sum()
    c.integrate(Pose2D(5.0, 3.0, 0.0), beams([2.0], [2.0]))
    assert not np.array_equal(c.logodds, g.logodds)


def test_from_occupancy_keeps_classes_and_lets_mapping_continue() -> None:
    occ = np.full((10, 12), -1, dtype=np.int8)
    occ[2, 3] = 100
    occ[4, 5] = 0
    occ[6, 7] = 50
    g = OccupancyGrid.from_occupancy(occ, 0.5, -1.0, -2.0)
    assert (g.width, g.height, g.origin_x_m, g.origin_y_m) == (12, 10, -1.0, -2.0)
    out = g.occupancy()
    assert out[2, 3] == 97 and out[4, 5] == 3 and out[6, 7] == 50
    assert (out == -1).sum() == 117
    change = g.integrate(Pose2D(0.0, 0.0, 0.0), beams([0.0], [2.0]))
    assert change.tiles and g.occupancy()[4, 6] == 70
    with pytest.raises(ValueError, match="-1"):
        OccupancyGrid.from_occupancy(np.array([[5, 101]]), 0.5, 0.0, 0.0)
    with pytest.raises(ValueError, match="2-D"):
        OccupancyGrid.from_occupancy(np.zeros(5), 0.5, 0.0, 0.0)


# --- bad input -------------------------------------------------------------------------------


@pytest.mark.parametrize("growth", ["fixed", "grow"])
def test_bad_input_is_rejected_with_a_reason_and_changes_nothing(growth: str) -> None:
    g = small_grid(growth=growth)
    with pytest.raises(ValueError, match="finite"):
        g.integrate(Pose2D(math.nan, 0.0, 0.0), beams([0.0], [1.0]))
    # The bad beam comes last: the good ones before it must not have been applied.
    for angle, rng in ((0.0, math.inf), (math.nan, 1.0), (0.0, -1.0), (0.0, math.nan), (0.0, 2e6)):
        with pytest.raises(ValueError, match=r"beam 2: .*within 0\.\.1e\+06 m and angles finite"):
            g.integrate(Pose2D(0.0, 0.0, 0.0), beams([0.1, 0.2, angle], [1.0, 1.0, rng]))
    with pytest.raises(ValueError, match="equally long"):
        g.integrate(Pose2D(0.0, 0.0, 0.0), Beams(0, np.zeros(2), np.zeros(3), np.zeros(2, dtype=np.bool_)))
    assert g.version == 0 and not g.known_mask().any() and (g.width, g.height) == (40, 30)


@pytest.mark.parametrize(
    ("kwargs", "key"),
    [
        ({"width_cells": 0}, "width_cells"),
        ({"resolution_m": -0.1}, "resolution_m"),
        ({"p_hit": 0.4}, "p_hit"),
        ({"p_miss": 1.2}, "p_miss"),
        ({"tile_size": 48}, "tile_size"),
        ({"growth": "sideways"}, "growth"),
        ({"origin_x_m": math.inf}, "origin_x_m"),
        ({"width_cells": 10_000, "height_cells": 10_000}, "max_cells"),
    ],
)
def test_config_errors_name_the_key(kwargs: dict[str, object], key: str) -> None:
    with pytest.raises(ValueError, match=f"^{key}:"):
        GridConfig(**kwargs)  # type: ignore[arg-type]


def test_the_kernel_loads_from_the_on_disk_cache_in_a_fresh_interpreter() -> None:
    # Replay must start fast: a new process loads the compiled kernel instead of compiling.
    code = (
        "import json; from mapping import grid_kernel as k; s = k.integrate_scan.stats;"
        "print(json.dumps([sum(s.cache_hits.values()), sum(s.cache_misses.values())]))"
    )
    # This process imported the kernel already, so the cache is filled (compiling writes it).
    cmd = [sys.executable, "-c", code]
    run = subprocess.run(cmd, capture_output=True, text=True, check=True, cwd=REPO_ROOT)
    hits, misses = json.loads(run.stdout)
    assert (hits, misses) == (1, 0)
