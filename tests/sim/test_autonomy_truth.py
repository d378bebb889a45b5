"""Ground truth of the autonomy runs: goal sampling, the reachable area, explored share."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mapping.grid import OccupancyGrid
from mapping.mapper import Mapper
from mapping.planning.costmap import CostmapConfig, obstacle_distance_m
from mapping.planning.planner import cost_field
from mapping.types import Pose2D
from sim.autonomy_truth import explored_share, reachable_free, sample_goals, shortest_costmap
from sim.evaluate import robot_config_for
from sim.simulation import SimConfig
from sim.world import box_world, corridor_office_world


def test_sampled_goals_are_reachable_with_room_to_turn() -> None:
    world = corridor_office_world()
    cfg = CostmapConfig()
    goals = sample_goals(world, world.start_pose, 30, np.random.default_rng(3), cfg)
    again = sample_goals(world, world.start_pose, 30, np.random.default_rng(3), cfg)
    assert goals == again and len(set(goals)) > 25
    dist = obstacle_distance_m(world.occupied, world.resolution_m, 2.0)
    field = cost_field(shortest_costmap(world, cfg), (world.start_pose.x_m, world.start_pose.y_m))
    assert field is not None
    for g in goals:
        col, row = world.world_to_cell(g.x_m, g.y_m)  # type: ignore[misc]
        assert dist[row, col] > cfg.circumscribed_radius_m + 0.1
        assert math.isfinite(field[row, col])
        assert -math.pi <= g.theta_rad <= math.pi


def test_reachable_free_and_explored_share() -> None:
    world = box_world(4.0, 3.0, 0.1)
    reach = reachable_free(world, world.start_pose)
    assert reach.sum() == (40 - 2) * (30 - 2)
    sim_cfg = SimConfig()
    mapper = Mapper(robot_config_for(sim_cfg, "odometry"))
    start_inv = world.start_pose.inverse()
    assert explored_share(mapper, reach, world, start_inv) == 0.0
    # A map (in the start frame) that knows the left half of the room as free.
    occ = np.full((40, 60), -1, dtype=np.int8)
    occ[:, :30] = 0
    mapper.grid = OccupancyGrid.from_occupancy(occ, 0.1, -3.0, -2.0)
    assert explored_share(mapper, reach, world, start_inv) == pytest.approx(19 / 38, abs=0.03)


def test_start_outside_the_world_is_refused() -> None:
    world = box_world(4.0, 3.0, 0.1)
    with pytest.raises(ValueError, match="outside"):
        reachable_free(world, Pose2D(-5.0, 0.0, 0.0))
