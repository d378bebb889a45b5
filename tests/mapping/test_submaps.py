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
RES_HALF_DIAG = 0.5 * math.sqrt(2) * 0.05
# A live grid that holds every ray of a scan in the room (so one walk serves both grids).
LIVE = GridConfig(width_cells=480, height_cells=400, resolution_m=0.05, p_hit=0.9)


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


def test_with_the_live_grid_a_scan_is_walked_once_and_the_submap_holds_what_the_live_grid_got() -> None:
    store, live, plain = SubmapStore(LIVE), OccupancyGrid(LIVE), OccupancyGrid(LIVE)
    anchor = Pose2D(1.03, -0.52, math.radians(30))
    poses = [Pose2D(1.3, -0.2, math.radians(40)), Pose2D(-2.0, 1.5, math.radians(190))]
    for k, pose in enumerate(poses):
        change = store.integrate(pose, cast(pose, k), Anchor(0, 0, anchor), live)
        assert change == plain.integrate(pose, cast(pose, k))
    assert live.logodds.tobytes() == plain.logodds.tobytes()  # the live grid as without submaps
    sub = store.submaps[(0, 0)]
    g = sub.grid
    assert g is not None and sub.scans == 2
    # The frame: the live lattice, unrotated, at the cell corner nearest the anchor.
    assert sub.pose.theta_rad == 0.0 and sub.pose == sub.composed_pose
    assert math.hypot(sub.pose.x_m - anchor.x_m, sub.pose.y_m - anchor.y_m) <= RES_HALF_DIAG
    assert anchor.compose(sub.frame_in_node).x_m == pytest.approx(sub.pose.x_m, abs=1e-12)
    dc = round((sub.pose.x_m + g.origin_x_m - live.origin_x_m) / CFG.resolution_m)
    dr = round((sub.pose.y_m + g.origin_y_m - live.origin_y_m) / CFG.resolution_m)
    # One walk for both: the submap's cells carry the kernel's "observed" stamp, no scan's.
    assert set(np.unique(g.stamps).tolist()) == {0, 1}
    # Every cell the scans observed, with the live grid's values (both started blank; the
    # submap may reach past the live grid, where nothing was observed).
    pad = max(g.width, g.height)
    lo = np.full((live.height + 2 * pad, live.width + 2 * pad), g.logodds[0, 0], np.float32)
    known = np.zeros(lo.shape, bool)
    lo[pad : pad + live.height, pad : pad + live.width] = live.logodds
    known[pad : pad + live.height, pad : pad + live.width] = live.known_mask()
    win = (slice(pad + dr, pad + dr + g.height), slice(pad + dc, pad + dc + g.width))
    assert g.known_mask().sum() == live.known_mask().sum() > 1000
    assert np.array_equal(g.known_mask(), known[win])
    assert g.logodds.tobytes() == np.ascontiguousarray(lo[win]).tobytes()


def test_after_its_anchor_moved_the_active_submap_takes_scans_in_its_moved_frame() -> None:
    store, live, plain = SubmapStore(LIVE), OccupancyGrid(LIVE), OccupancyGrid(LIVE)
    anchor = Pose2D(0.0, 1.0, 0.0)
    first = Pose2D(0.2, 1.0, 0.1)
    store.integrate(first, cast(first), Anchor(0, 0, anchor), live)
    plain.integrate(first, cast(first))
    sub = store.submaps[(0, 0)]
    start = sub.pose
    # A closure moves the anchor while the submap is active.
    moved = Pose2D(0.3, 0.8, math.radians(5))
    store.update_poses(0, np.array([[moved.x_m, moved.y_m, moved.theta_rad]]))
    assert sub.pose == moved.compose(sub.frame_in_node) and sub.pose != start
    assert [s.key for s in store.moved()] == [(0, 0)]
    pose = Pose2D(-2.5, -1.0, math.radians(100))
    change = store.integrate(pose, cast(pose, 1), Anchor(0, 0, moved), live)
    assert change == plain.integrate(pose, cast(pose, 1))
    assert live.logodds.tobytes() == plain.logodds.tobytes()
    # That scan's hits are in the submap where its moved frame puts them (its own walk).
    g = sub.grid
    assert g is not None and int(g.stamps.max()) > 1
    local = pose.relative_to(sub.pose)
    beams = cast(pose, 1)
    a = local.theta_rad + beams.angles_rad
    occ = g.occupancy()
    cells = [
        g.world_to_cell(float(local.x_m + r * math.cos(t)), float(local.y_m + r * math.sin(t)))
        for r, t in zip(beams.ranges_m, a, strict=True)
    ]
    assert np.mean([occ[c[1], c[0]] > 50 for c in cells if c is not None]) > 0.95
