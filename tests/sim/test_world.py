"""World raycasts hit known distances; terrain and image worlds."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from PIL import Image

from sim.world import World, box_world, corridor_office_world, world_from_image, world_from_map


def test_box_world_axis_rays_hit_the_inner_wall_faces() -> None:
    world = box_world(10.0, 10.0, 0.1)  # border cells span [0, 0.1) and [9.9, 10)
    angles = np.array([0.0, math.pi / 2, math.pi, -math.pi / 2, math.pi / 4])
    d = world.raycast(5.0, 5.0, angles, 20.0)
    np.testing.assert_allclose(d, [4.9, 4.9, 4.9, 4.9, 4.9 * math.sqrt(2)], atol=1e-9)


def test_nothing_within_max_range_gives_inf() -> None:
    world = box_world(10.0, 10.0, 0.1)
    d = world.raycast(5.0, 5.0, np.array([0.0, 1.0]), 4.0)
    assert np.all(np.isinf(d))


def test_start_inside_a_wall_gives_zero() -> None:
    world = box_world(10.0, 10.0, 0.1)
    assert world.raycast(0.05, 5.0, np.array([0.0]), 5.0)[0] == 0.0


def test_thin_leg_blocks_only_rays_through_its_cell() -> None:
    occ = np.zeros((100, 100), dtype=bool)
    occ[50, 70] = True  # one 5 cm leg, cell spans x [3.5, 3.55), y [2.5, 2.55)
    world = World(occ, 0.05)
    on = world.raycast(1.0, 2.525, np.array([0.0]), 10.0)[0]
    beside = world.raycast(1.0, 2.6, np.array([0.0]), 10.0)[0]
    assert on == pytest.approx(2.5)
    assert math.isinf(beside)


@settings(max_examples=200, deadline=None)
@given(
    x0=st.floats(0.2, 3.9),
    y0=st.floats(2.0, 8.0),
    angle=st.floats(-1.0, 1.0),
)
def test_rays_toward_a_straight_wall_travel_the_secant_distance(x0: float, y0: float, angle: float) -> None:
    res = 0.1
    occ = np.zeros((100, 100), dtype=bool)
    occ[:, 40:] = True  # wall face at x = 4.0
    world = World(occ, res, origin_x_m=0.0, origin_y_m=0.0)
    expected = (4.0 - x0) / math.cos(angle)
    y_hit = y0 + expected * math.sin(angle)
    if not 0.0 <= y_hit < 10.0:
        return
    d = world.raycast(x0, y0, np.array([angle]), 50.0)[0]
    assert d == pytest.approx(expected, abs=1e-9)


def test_origin_offsets_are_honoured() -> None:
    occ = np.zeros((20, 20), dtype=bool)
    occ[:, 19] = True
    world = World(occ, 0.5, origin_x_m=-5.0, origin_y_m=-5.0)  # wall face at x = 4.5
    assert world.raycast(0.0, 0.0, np.array([0.0]), 20.0)[0] == pytest.approx(4.5)
    assert world.world_to_cell(-5.0, -5.0) == (0, 0)
    assert world.world_to_cell(5.0, 0.0) is None
    assert world.cell_to_world(0, 0) == (-4.75, -4.75)


def test_default_world_is_deterministic_and_has_thin_chair_legs() -> None:
    a, b = corridor_office_world(), corridor_office_world()
    assert np.array_equal(a.occupied, b.occupied)
    # A chair leg at (11.4 + 0.3, 7.45) is a single cell with free cells all around it.
    col, row = a.world_to_cell(11.7, 7.45) or (-1, -1)
    patch = a.occupied[row - 3 : row + 4, col - 3 : col + 4]
    assert patch.sum() == 1  # exactly one cell, surrounded by free cells
    assert not a.is_occupied(a.start_pose.x_m, a.start_pose.y_m)


def test_ramp_pitches_nose_up_uphill_and_rolls_sideways() -> None:
    world = corridor_office_world()
    pitch, roll = world.attitude(6.0, 2.2, 0.0)  # first ramp rises toward +x
    assert pitch == pytest.approx(-math.radians(8.0))
    assert roll == pytest.approx(0.0, abs=1e-12)
    pitch, roll = world.attitude(6.0, 2.2, -math.pi / 2)  # uphill on the robot's left
    assert pitch == pytest.approx(0.0, abs=1e-12)
    assert roll == pytest.approx(math.radians(8.0))
    assert world.attitude(2.0, 2.2, 0.0) == (0.0, 0.0)


def test_png_map_becomes_a_world_with_row_zero_at_the_bottom(tmp_path: Path) -> None:
    img = np.full((40, 60), 254, dtype=np.uint8)
    img[0, :] = 0  # top image row: highest y
    img[:, 0] = 0
    img[39, :] = 0
    img[:, 59] = 0
    img[5, 30] = 0
    path = tmp_path / "room.png"
    Image.fromarray(img).save(path)
    world = world_from_image(path, 0.1)
    assert world.occupied.shape == (40, 60)
    assert world.occupied[34, 30]  # image row 5 from the top
    assert not world.occupied[5, 30]
    assert not world.is_occupied(world.start_pose.x_m, world.start_pose.y_m)
    up = world.raycast(3.05, 1.0, np.array([math.pi / 2]), 10.0)[0]
    assert up == pytest.approx(2.4)


def test_a_replayed_map_serves_as_a_world(tmp_path: Path) -> None:
    from mapping import mapfiles
    from mapping.grid import GridConfig, OccupancyGrid

    grid = OccupancyGrid(
        GridConfig(width_cells=60, height_cells=40, resolution_m=0.1, origin_x_m=-3.0, origin_y_m=-2.0)
    )
    logodds = np.full((40, 60), -2.0, dtype=np.float32)  # all known free ...
    logodds[:, :5] = 0.0  # ... but an unknown strip on the left
    logodds[10, :] = 3.0  # a wall along row 10 (y = -1.0 .. -0.9)
    known = logodds != 0.0
    grid = OccupancyGrid.from_logodds(logodds, known, 0.1, -3.0, -2.0, grid.config)
    mapfiles.save_pgm_yaml(grid, tmp_path / "map.pgm")
    world = world_from_map(tmp_path / "map.yaml")
    assert world.resolution_m == pytest.approx(0.1)
    assert (world.origin_x_m, world.origin_y_m) == pytest.approx((-3.0, -2.0))
    assert world.occupied[10, 30] and not world.occupied[20, 30]
    up = world.raycast(0.05, 1.0, np.array([-math.pi / 2]), 10.0)[0]
    assert up == pytest.approx(1.0 - (-0.9))
    start = world.start_pose
    assert start.x_m > -3.0 + 0.5  # not in the unknown strip
    assert not world.is_occupied(start.x_m, start.y_m)
    assert world_from_map(tmp_path / "map.pgm").occupied.shape == (40, 60)  # the image, YAML beside it


_GRID_520x220 = np.zeros((220, 520), dtype=bool)


@settings(max_examples=300, deadline=None)
@given(
    col=st.integers(0, 519),
    row=st.integers(0, 219),
    fx=st.floats(0.0, 0.999),
    fy=st.floats(0.0, 0.999),
    ox=st.floats(-50.0, 50.0),
    oy=st.floats(-50.0, 50.0),
)
def test_world_cell_round_trips(col: int, row: int, fx: float, fy: float, ox: float, oy: float) -> None:
    world = World(_GRID_520x220, 0.05, ox, oy)
    cx, cy = world.cell_to_world(col, row)
    assert world.world_to_cell(cx, cy) == (col, row)
    res = world.resolution_m
    x, y = ox + (col + fx) * res, oy + (row + fy) * res
    cell = world.world_to_cell(x, y)
    assert cell is not None
    assert abs(cell[0] - col) <= 1 and abs(cell[1] - row) <= 1  # float rounding at a cell edge
    assert world.world_to_cell(ox - 1e-6 * res - 1e-9, cy) is None
    assert world.world_to_cell(ox + world.width * res + 1e-9, cy) is None


def test_office_floor_rooms_are_connected_through_doors() -> None:
    from scipy import ndimage

    from sim.world import office_floor_world

    world = office_floor_world(24.0, 12.0, 0.1, seed=5)
    assert world.occupied.shape == (120, 240)
    assert world.occupied[0, :].all() and world.occupied[:, -1].all()
    labels, _ = ndimage.label(~world.occupied, structure=np.ones((3, 3), dtype=bool))
    sizes = np.bincount(labels.ravel())[1:]
    assert sizes.max() > 0.99 * sizes.sum()  # one connected floor (pillars may nick corners)
    assert np.array_equal(world.occupied, office_floor_world(24.0, 12.0, 0.1, seed=5).occupied)
    # The inner wall at x = 8 m has a door in each row of rooms: a 1.2 m gap.
    col = round(8.0 / 0.1)
    assert 0 < (~world.occupied[1:59, col]).sum() <= 13
