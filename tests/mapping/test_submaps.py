"""Submaps: local grids that grow to their scans, finish cropped, and know when they moved."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mapping.grid import GridConfig, OccupancyGrid
from mapping.submaps import BASE_KEY, Anchor, SubmapConfig, SubmapStore, moved_by
from mapping.types import Pose2D
from tests.mapping.submap_world import cast

CFG = GridConfig(width_cells=256, height_cells=192, resolution_m=0.05, p_hit=0.9)


def test_a_submap_holds_its_scans_in_the_anchor_frame_and_grows_to_fit_them() -> None:
    store = SubmapStore(CFG)
    anchor = Pose2D(1.0, -0.5, math.radians(30))
    pose = Pose2D(1.3, -0.2, math.radians(40))
    beams = cast(pose)
    store.integrate(pose, beams, Anchor(0, 0, anchor))
    sub = store.submaps[(0, 0)]
    assert sub.grid is not None and sub.scans == 1
    # Every hit is inside the local grid (it grew), and lies where the anchor frame says.
    local = pose.relative_to(anchor)
    hits = np.flatnonzero(beams.hit)
    a = local.theta_rad + beams.angles_rad[hits]
    xs = local.x_m + beams.ranges_m[hits] * np.cos(a)
    ys = local.y_m + beams.ranges_m[hits] * np.sin(a)
    g = sub.grid
    cells = [g.world_to_cell(float(x), float(y)) for x, y in zip(xs, ys, strict=True)]
    assert all(c is not None for c in cells)
    occ = g.occupancy()
    assert np.mean([occ[r, c] > 50 for c, r in cells if c is not None]) > 0.95
    assert g.width % store.config.tile_size == 0 and g.height % store.config.tile_size == 0
    # A scan taken farther away makes the submap grow (whole tiles), keeping what it had.
    size, before = (g.width, g.height), g.occupancy()[g.known_mask()].copy()
    far = Pose2D(-3.5, 2.5, math.radians(200))
    store.integrate(far, cast(far), Anchor(0, 0, anchor))
    assert sub.grid is g and (g.width, g.height) != size and sub.scans == 2
    assert g.width % store.config.tile_size == 0 and g.height % store.config.tile_size == 0
    assert g.known_mask().sum() > before.size


def test_the_next_anchor_finishes_the_active_submap_cropped_to_what_it_saw() -> None:
    store = SubmapStore(CFG)
    p0 = Pose2D(0.0, 0.0, 0.0)
    store.integrate(p0, cast(p0), Anchor(0, 0, p0))
    first = store.submaps[(0, 0)]
    assert first.grid is not None
    lo_before, known_before = first.grid.logodds.copy(), first.grid.known_mask()
    p1 = Pose2D(1.0, 0.0, 0.0)
    store.integrate(p1, cast(p1), Anchor(0, 5, p1))
    assert store.active is store.submaps[(0, 5)] and first.grid is None
    assert first.logodds is not None and first.known is not None
    # Cropped to the observed cells: the same observed cells and values, fewer cells.
    assert first.known.sum() == known_before.sum()
    assert np.array_equal(np.sort(first.logodds[first.known]), np.sort(lo_before[known_before]))
    assert first.logodds.size < lo_before.size
    assert (
        first.known[0].any()
        and first.known[-1].any()
        and first.known[:, 0].any()
        and first.known[:, -1].any()
    )


def test_moved_by_bounds_the_motion_of_every_point() -> None:
    a = Pose2D(0.0, 0.0, 0.0)
    assert moved_by(a, a, 10.0) == 0.0
    assert moved_by(a, Pose2D(0.3, 0.4, 0.0), 10.0) == pytest.approx(0.5)
    assert moved_by(a, Pose2D(0.0, 0.0, 0.01), 10.0) == pytest.approx(0.1)
    assert moved_by(
        Pose2D(0.0, 0.0, math.pi - 0.01), Pose2D(0.0, 0.0, -math.pi + 0.01), 1.0
    ) == pytest.approx(0.02)


def test_only_submaps_that_moved_beyond_the_tolerance_are_due() -> None:
    store = SubmapStore(CFG, SubmapConfig(tolerance_m=0.02))
    for node in (0, 1, 2):
        p = Pose2D(float(node), 0.0, 0.0)
        store.integrate(p, cast(p), Anchor(0, node, p))
    base = OccupancyGrid(CFG)
    store.set_base(base)
    assert store.moved() == []
    poses = np.array([[0.0, 0.0, 0.0], [1.001, 0.0, 0.0], [2.0, 0.5, 0.0]])
    store.update_poses(0, poses)
    assert [s.key for s in store.moved()] == [(0, 2)]  # 1 mm is within the tolerance
    assert store.submaps[BASE_KEY].pose == Pose2D(0.0, 0.0, 0.0)  # the base never moves
    store.update_poses(1, poses + 5.0)  # another generation's nodes: not these submaps
    assert store.submaps[(0, 2)].pose == Pose2D(2.0, 0.5, 0.0)


def test_config_is_validated() -> None:
    with pytest.raises(ValueError, match="keyframes_per_submap"):
        SubmapConfig(keyframes_per_submap=0)
    with pytest.raises(ValueError, match="tolerance_m"):
        SubmapConfig(tolerance_m=-1.0)
    with pytest.raises(ValueError, match="tile_size"):
        SubmapConfig(tile_size=24)
