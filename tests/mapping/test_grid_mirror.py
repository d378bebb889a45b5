"""One ray walk for two grids: the mirror gets exactly the updates the grid got."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mapping.grid import GridConfig, Mirror, OccupancyGrid
from mapping.types import Pose2D
from tests.mapping.submap_world import cast

RES = 0.05
CFG = GridConfig(width_cells=256, height_cells=192, resolution_m=RES, p_hit=0.9, distance_fade_m=4.0)


def _local(width: int, height: int, origin_cells: tuple[int, int]) -> OccupancyGrid:
    """A blank grid of the mirror's shape, its own origin ``origin_cells`` (whole cells)."""
    return OccupancyGrid(
        GridConfig(
            width_cells=width,
            height_cells=height,
            resolution_m=RES,
            origin_x_m=origin_cells[0] * RES,
            origin_y_m=origin_cells[1] * RES,
            p_hit=CFG.p_hit,
            distance_fade_m=CFG.distance_fade_m,
        )
    )


def _assert_window(mirror: OccupancyGrid, blank: OccupancyGrid, dc: int, dr: int) -> None:
    """``mirror`` holds ``blank``'s cells ``[dr:, dc:]`` where they overlap, unknown elsewhere."""
    expect_lo = np.full(mirror.logodds.shape, OccupancyGrid(CFG).logodds[0, 0], np.float32)  # l0
    expect_known = np.zeros(mirror.logodds.shape, bool)
    c0, r0 = max(dc, 0), max(dr, 0)
    c1, r1 = min(dc + mirror.width, blank.width), min(dr + mirror.height, blank.height)
    if c1 > c0 and r1 > r0:
        win = (slice(r0, r1), slice(c0, c1))
        loc = (slice(r0 - dr, r1 - dr), slice(c0 - dc, c1 - dc))
        expect_lo[loc] = blank.logodds[win]
        expect_known[loc] = blank.known_mask()[win]
    assert mirror.logodds.tobytes() == expect_lo.tobytes()
    assert np.array_equal(mirror.known_mask(), expect_known)


@settings(max_examples=30, deadline=None)
@given(
    dc=st.integers(min_value=-60, max_value=200),
    dr=st.integers(min_value=-60, max_value=150),
    frame_cells=st.tuples(st.integers(-20, 20), st.integers(-20, 20)),
    x_cm=st.integers(-300, 300),
    y_cm=st.integers(-250, 250),
    th_mrad=st.integers(-3141, 3141),
)
def test_the_mirror_gets_the_same_update_of_every_cell_and_the_grid_is_unchanged(
    dc: int, dr: int, frame_cells: tuple[int, int], x_cm: int, y_cm: int, th_mrad: int
) -> None:
    x, y, th = x_cm / 100 + 0.003, y_cm / 100 + 0.007, th_mrad / 1000
    # A live grid with a history (so its values differ from the mirror's), and a blank twin.
    live, plain, blank = OccupancyGrid(CFG), OccupancyGrid(CFG), OccupancyGrid(CFG)
    before = Pose2D(0.4, -0.3, 0.2)
    for g in (live, plain):
        g.integrate(before, cast(before, 1))
    # The mirror: its frame whole cells off the world origin, its cell (0, 0) at live cell (dc, dr).
    fx, fy = frame_cells[0] * RES, frame_cells[1] * RES
    origin = (
        round((live.origin_x_m - fx) / RES) + dc,
        round((live.origin_y_m - fy) / RES) + dr,
    )
    mirror = _local(96, 80, origin)
    poses = [Pose2D(x, y, th), Pose2D(x + 0.2, y - 0.1, th + 0.3)]
    for k, pose in enumerate(poses):
        beams = cast(pose, 10 + k)
        change = live.integrate(pose, beams, mirror=Mirror(mirror, fx, fy))
        assert change == plain.integrate(pose, beams)
        blank.integrate(pose, beams)
    # The grid itself: byte for byte what it is without a mirror.
    assert live.logodds.tobytes() == plain.logodds.tobytes()
    assert np.array_equal(live.stamps, plain.stamps)
    # The mirror: the window of a blank grid that got the same scans, nothing outside it.
    _assert_window(mirror, blank, dc, dr)


def test_the_offset_follows_a_growth_of_the_grid() -> None:
    grow = GridConfig(width_cells=64, height_cells=64, resolution_m=RES, growth="grow", max_cells=10**6)
    live, blank = OccupancyGrid(grow), OccupancyGrid(grow)
    mirror = _local(256, 256, (-128, -128))
    pose = Pose2D(-2.5, 2.0, 0.0)
    change = live.integrate(pose, cast(pose), mirror=Mirror(mirror, 0.0, 0.0))
    blank.integrate(pose, cast(pose))
    assert change.grew and live.width > 64
    assert blank.width == live.width and blank.origin_x_m == live.origin_x_m
    dc = round((mirror.origin_x_m - live.origin_x_m) / RES)
    dr = round((mirror.origin_y_m - live.origin_y_m) / RES)
    assert mirror.known_mask().sum() == blank.known_mask().sum() > 1000  # all of it, after the growth
    _assert_window(mirror, blank, dc, dr)


def test_a_mirror_off_the_lattice_or_of_another_resolution_is_refused() -> None:
    live = OccupancyGrid(CFG)
    pose = Pose2D(0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="lattice"):
        live.integrate(pose, cast(pose), mirror=Mirror(_local(64, 64, (0, 0)), 0.3 * RES, 0.0))
    coarse = OccupancyGrid(GridConfig(width_cells=64, height_cells=64, resolution_m=0.1))
    with pytest.raises(ValueError, match="resolution"):
        live.integrate(pose, cast(pose), mirror=Mirror(coarse, 0.0, 0.0))
