"""The map's obstacle cells round the robot, for the controller's footprint check."""

from __future__ import annotations

import numpy as np

from mapping.planning.costmap import CostmapConfig, build_costmap
from mapping.planning.local_obstacles import map_obstacles


def test_obstacle_cells_within_reach_only() -> None:
    occ = np.zeros((100, 200), dtype=np.int8)  # 10 m x 5 m at 0.05 m
    occ[:, 60] = 100  # a wall at x = 3.025 m
    occ[:, 190] = 100  # another far away, at x = 9.525 m
    cm = build_costmap(occ, 0.05, 0.0, 0.0, CostmapConfig())
    pts = map_obstacles(cm, 2.0, 2.5, reach_m=1.5)
    assert pts.shape[1] == 2 and len(pts) > 0
    np.testing.assert_allclose(pts[:, 0], 3.025)
    assert pts[:, 1].min() >= 1.0 - 0.05 and pts[:, 1].max() <= 4.0 + 0.05
    assert map_obstacles(cm, 20.0, 2.5).shape == (0, 2)  # off the map: nothing
    assert len(map_obstacles(cm, 9.0, 2.5, reach_m=1.0)) == 40  # the far wall from y 1.5 to 3.5
