"""SeenWalls: the true hits of every scan, bounded by the walls seen, not the scans taken."""

from __future__ import annotations

import numpy as np

from mapping.grid import OccupancyGrid
from mapping.types import Pose2D
from sim.scoring import SeenWalls, map_scores
from sim.simulation import SimConfig, Simulation


def test_seen_walls_stay_bounded_and_score_the_same_as_every_point_kept() -> None:
    sim = Simulation(SimConfig(seed=2))
    start = sim.true_pose()
    poses = [start.compose(Pose2D(0.02 * (k % 10), 0.0, 0.05 * (k % 7))) for k in range(600)]
    folded = SeenWalls(fold_points=5000)
    everything = SeenWalls(fold_points=10**9)
    sizes = []
    for pose in poses:
        folded.add(sim, pose)
        everything.add(sim, pose)
        sizes.append(folded.points().shape[0])
    raw = everything.points()
    kept = folded.points()
    # 600 scans from 70 distinct poses: the raw store holds every scan's hits again.
    unique = np.unique(np.floor(raw / folded.quantum_m).astype(np.int64), axis=0).shape[0]
    assert raw.shape[0] > 5 * unique
    assert max(sizes) <= 2 * unique + 5000 + 700  # the set, what came since, one scan
    assert kept.shape[0] <= 2 * unique + 5000 + 700
    # Every kept point is a raw one, and every raw point's square is still represented.
    raw_keys = {tuple(k) for k in np.floor(raw / folded.quantum_m).astype(np.int64)}
    kept_keys = {tuple(k) for k in np.floor(kept / folded.quantum_m).astype(np.int64)}
    assert kept_keys == raw_keys
    # The scores (map cells of 5 cm) do not change. The map: the walls seen from the first
    # 2 poses only, so recall is well below 1 and depends on which points are kept.
    t = start.inverse()
    c, s = np.cos(t.theta_rad), np.sin(t.theta_rad)
    first = everything.points()[: sum(sim.laser.true_hit_points(p, 4.0).shape[0] for p in poses[:2])]
    mx = t.x_m + c * first[:, 0] - s * first[:, 1]
    my = t.y_m + s * first[:, 0] + c * first[:, 1]
    occ = np.zeros((400, 400), dtype=np.int8)
    occ[np.floor((my + 10.0) / 0.05).astype(int), np.floor((mx + 10.0) / 0.05).astype(int)] = 100
    grid = OccupancyGrid.from_occupancy(occ, 0.05, -10.0, -10.0)
    want = map_scores(grid, sim.world, raw, t)
    assert want[0] > 0.9 and 0.05 < want[1] < 0.95
    assert map_scores(grid, sim.world, kept, t) == want
