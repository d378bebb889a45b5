"""The obstacles the local controller checks the footprint against: the latest scan plus
the map's own obstacle cells round the robot.

The scan alone is not enough: the laser sees 240 degrees, so a turn on the spot swings the
rear of the body through a sector it cannot see, and a wall or door frame mapped a moment
ago is then invisible to the check (in the simulator that was the contact of most stuck
goals). The map's obstacle cells are in the same frame as the pose estimate they were
mapped with, so near the robot their geometry relative to the body is as good as the scan's.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from mapping.planning.costmap import OBSTACLE, SCAN, Costmap

PointArray = npt.NDArray[np.float64]

#: Map obstacle cells within this box half-size (m) of the robot's centre are checked: the
#: body's half diagonal plus the controller's longest roll-out travel, with room to spare.
REACH_M = 1.8


def map_obstacles(costmap: Costmap, x_m: float, y_m: float, reach_m: float = REACH_M) -> PointArray:
    """Centres [n, 2] of the costmap's obstacle cells (mapped or latest scan) within
    ``reach_m`` (box) of (x, y)."""
    res = costmap.resolution_m
    c0 = max(0, math.floor((x_m - reach_m - costmap.origin_x_m) / res))
    c1 = min(costmap.width, math.ceil((x_m + reach_m - costmap.origin_x_m) / res))
    r0 = max(0, math.floor((y_m - reach_m - costmap.origin_y_m) / res))
    r1 = min(costmap.height, math.ceil((y_m + reach_m - costmap.origin_y_m) / res))
    if c0 >= c1 or r0 >= r1:
        return np.zeros((0, 2))
    window = costmap.layer[r0:r1, c0:c1]
    rows, cols = np.nonzero((window == OBSTACLE) | (window == SCAN))
    xs = costmap.origin_x_m + (cols + c0 + 0.5) * res
    ys = costmap.origin_y_m + (rows + r0 + 0.5) * res
    return np.column_stack((xs, ys)).astype(np.float64)
