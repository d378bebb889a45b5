"""Re-composing the global grid from submaps: the synthetic loop, exactness, changed tiles."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mapping import compose
from mapping.grid import GridConfig, OccupancyGrid
from mapping.submaps import Anchor, SubmapConfig, SubmapStore
from mapping.types import Pose2D
from tests.mapping.submap_world import cast, drift, loop, wall_distance

RES = 0.05
CFG = GridConfig(width_cells=256, height_cells=192, resolution_m=RES, p_hit=0.9)
PER_SUBMAP = 6
BIG = GridConfig(width_cells=512, height_cells=448, resolution_m=RES, p_hit=0.9)


def occupied_distances(grid: OccupancyGrid) -> np.ndarray:
    rows, cols = np.nonzero(grid.occupancy() > 50)
    xs = grid.origin_x_m + (cols + 0.5) * RES
    ys = grid.origin_y_m + (rows + 0.5) * RES
    return wall_distance(xs, ys)


def drifted_run(
    one_walk: bool = False, cfg: GridConfig = CFG
) -> tuple[OccupancyGrid, SubmapStore, list[Pose2D]]:
    """Scans at the true poses, integrated at drifted estimates (live grid + submaps;
    ``one_walk``: through ``SubmapStore.integrate`` with the live grid, as the mapper does)."""
    truth = loop()
    live = OccupancyGrid(cfg)
    store = SubmapStore(cfg, SubmapConfig(keyframes_per_submap=PER_SUBMAP))
    estimates = []
    for k, true_pose in enumerate(truth):
        i = k // PER_SUBMAP
        est = drift(i).compose(true_pose)
        estimates.append(est)
        anchor_node = i * PER_SUBMAP
        anchor_pose = drift(i).compose(truth[anchor_node])
        beams = cast(true_pose, k)
        if one_walk:
            store.integrate(est, beams, Anchor(0, anchor_node, anchor_pose), live)
        else:
            live.integrate(est, beams)
            store.integrate(est, beams, Anchor(0, anchor_node, anchor_pose))
    return live, store, truth


@pytest.mark.parametrize("one_walk", [False, True], ids=["anchor_frames", "one_walk"])
def test_after_the_closure_the_composed_walls_fall_on_the_true_walls(one_walk: bool) -> None:
    # One walk needs a live grid that holds every ray of a scan (else each grid walks its own).
    live, store, truth = drifted_run(one_walk, BIG if one_walk else CFG)
    if one_walk:  # the active submap took its scans in the live grid's walk ("observed" stamps)
        assert store.active is not None and store.active.grid is not None
        assert set(np.unique(store.active.grid.stamps).tolist()) == {0, 1}
    before = occupied_distances(live)
    # Before: the drifted scans put walls well away from the true walls.
    assert np.mean(before > 1.5 * RES) > 0.2
    assert before.max() > 5 * RES
    # The loop closure: the optimiser moves every node to its true pose.
    store.update_poses(0, np.array([[p.x_m, p.y_m, p.theta_rad] for p in truth]))
    assert store.dirty and len(store.moved()) == len(store.submaps) - 1  # the first did not move
    job = compose.prepare(store, live)
    assert job is not None
    tiles = compose.apply(compose.run(job, live), live, [])
    assert tiles
    after = occupied_distances(live)
    # Every occupied cell is the wall's cell or its neighbour ("within one cell").
    assert after.size > 400 and after.max() <= 1.5 * RES
    # And the walls are there: points along the room walls the loop saw have an occupied
    # cell within one cell.
    occ = live.occupancy() > 50
    xs = np.linspace(-4.9, 4.9, 200)
    found = 0
    for x in xs:
        for y in (-4.0, 4.0):
            c, r = live.world_to_cell(x, y - math.copysign(0.01, y)) or (0, 0)
            found += bool(occ[max(r - 1, 0) : r + 2, max(c - 1, 0) : c + 2].any())
    assert found / (2 * len(xs)) > 0.9
    # Nothing left to do until the poses change again.
    assert store.moved() == [] and compose.prepare(store, live) is None


def test_a_single_unmoved_submap_composes_to_its_own_cells_bit_for_bit() -> None:
    store = SubmapStore(CFG, SubmapConfig(keyframes_per_submap=100))
    live = OccupancyGrid(CFG)
    for k, pose in enumerate(loop(12)):
        b = cast(pose, k)
        live.integrate(pose, b)
        store.integrate(pose, b, Anchor(0, 0, Pose2D(0.0, 0.0, 0.0)))
    before = live.logodds.copy(), live.known_mask().copy()
    job = compose.prepare(store, live, force=True)
    assert job is not None
    result = compose.run(job, live)
    # The submap grid has the same cell lattice (its origin is whole cells off the map's),
    # so composing it gives the live grid's cells exactly: no tile differs.
    assert result.tiles == set()
    compose.apply(result, live, [])
    assert np.array_equal(live.logodds, before[0]) and np.array_equal(live.known_mask(), before[1])


def test_scans_integrated_while_composing_are_kept() -> None:
    live, store, truth = drifted_run()
    store.update_poses(0, np.array([[p.x_m, p.y_m, p.theta_rad] for p in truth]))
    job = compose.prepare(store, live)
    assert job is not None
    # Meanwhile the mapper goes on: one more scan into both.
    extra_pose = Pose2D(-3.0, 2.0, 0.3)
    extra = cast(extra_pose, 99)
    live_change = live.integrate(extra_pose, extra)
    result = compose.run(job, live)
    # The composed region plus that scan, as if it came after the composition.
    reference = OccupancyGrid.from_logodds(
        result.logodds, result.known, RES, live.origin_x_m, live.origin_y_m, CFG
    )
    reference.integrate(extra_pose, extra)
    tiles = compose.apply(result, live, [(extra_pose, extra)])
    assert tiles is not None and live_change.tiles <= tiles
    assert set(np.unique(live.stamps).tolist()) == {0, 1}  # normalised: no stale scan numbers
    assert (job.col0, job.row0, job.col1, job.row1) == (0, 0, CFG.width_cells, CFG.height_cells)
    assert np.array_equal(live.logodds, reference.logodds)
    assert np.array_equal(live.known_mask(), reference.known_mask())


def test_changed_tiles_are_only_where_the_content_differs() -> None:
    live, store, truth = drifted_run()
    old = live.logodds.copy(), live.known_mask().copy()
    store.update_poses(0, np.array([[p.x_m, p.y_m, p.theta_rad] for p in truth]))
    job = compose.prepare(store, live)
    assert job is not None
    tiles = compose.apply(compose.run(job, live), live, [])
    assert tiles is not None
    ts = CFG.tile_size
    for tc in range(-(-CFG.width_cells // ts)):
        for tr in range(-(-CFG.height_cells // ts)):
            sl = (slice(tr * ts, (tr + 1) * ts), slice(tc * ts, (tc + 1) * ts))
            same = np.array_equal(live.logodds[sl], old[0][sl]) and np.array_equal(
                live.known_mask()[sl], old[1][sl]
            )
            assert ((tc, tr) in tiles) == (not same)


def test_a_composition_for_another_geometry_is_refused() -> None:
    live, store, truth = drifted_run()
    store.update_poses(0, np.array([[p.x_m, p.y_m, p.theta_rad] for p in truth]))
    job = compose.prepare(store, live)
    assert job is not None
    result = compose.run(job, live)
    live.resize(64, 0, live.width + 64, live.height)
    before = live.logodds.copy()
    assert compose.apply(result, live, []) is None
    assert np.array_equal(live.logodds, before)


@settings(max_examples=25, deadline=None)
@given(
    dx=st.integers(min_value=-40, max_value=40),
    dy=st.integers(min_value=-40, max_value=40),
    quarter=st.integers(min_value=0, max_value=3),
)
def test_a_submap_moved_by_whole_cells_and_quarter_turns_lands_cell_for_cell(
    dx: int, dy: int, quarter: int
) -> None:
    """Resampling is exact for lattice motions: whole-cell shifts and quarter turns."""
    store = SubmapStore(CFG)
    anchor = Pose2D(0.0, 0.0, 0.0)
    for k, pose in enumerate(loop(6)):
        store.integrate(pose, cast(pose, k), Anchor(0, 0, anchor))
    sub = store.submaps[(0, 0)]
    lo, known, ox, oy = sub.arrays()
    grid = OccupancyGrid(CFG)
    sub.pose = Pose2D(dx * RES, dy * RES, quarter * math.pi / 2)
    job = compose.prepare(store, grid, force=True)
    assert job is not None
    composed, stamps = compose.compose_region(job)
    full_lo = np.zeros((CFG.height_cells, CFG.width_cells), np.float32)
    full_known = np.zeros((CFG.height_cells, CFG.width_cells), bool)
    full_lo[job.row0 : job.row1, job.col0 : job.col1] = composed
    full_known[job.row0 : job.row1, job.col0 : job.col1] = stamps != 0
    # Where every observed submap cell should land: rotate its centre, shift, find the cell.
    rows, cols = np.nonzero(known)
    lx, ly = ox + (cols + 0.5) * RES, oy + (rows + 0.5) * RES
    c, s = round(math.cos(sub.pose.theta_rad)), round(math.sin(sub.pose.theta_rad))
    wx, wy = c * lx - s * ly + dx * RES, s * lx + c * ly + dy * RES
    gc = np.floor((wx - grid.origin_x_m) / RES).astype(int)
    gr = np.floor((wy - grid.origin_y_m) / RES).astype(int)
    inside = (gc >= 0) & (gc < CFG.width_cells) & (gr >= 0) & (gr < CFG.height_cells)
    assert inside.sum() > 1000
    assert full_known[gr[inside], gc[inside]].all()
    assert np.array_equal(full_lo[gr[inside], gc[inside]], lo[rows[inside], cols[inside]])
    assert full_known.sum() == inside.sum()  # and nothing else


def test_two_threads_compose_the_same_region_as_one() -> None:
    live, store, truth = drifted_run()
    # Move every node by a different rigid correction, so pieces overlap at odd angles.
    poses = np.array([[p.x_m + 0.01 * i, p.y_m - 0.02, p.theta_rad + 0.003 * i] for i, p in enumerate(truth)])
    store.update_poses(0, poses)
    job = compose.prepare(store, live)
    assert job is not None and len(job.pieces) > 5
    one = compose.run(job, live, threads=1)
    lo1, st1 = one.logodds.copy(), one.stamps.copy()
    two = compose.run(job, live, threads=2, threaded_cells=0)
    three = compose.run(job, live, threads=3, threaded_cells=0)
    for other in (two, three):
        assert other.logodds.tobytes() == lo1.tobytes()
        assert np.array_equal(other.stamps, st1)
        assert other.tiles == one.tiles and one.tiles
    assert set(np.unique(st1).tolist()) == {0, 1}
