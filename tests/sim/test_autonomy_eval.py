"""The scripted autonomy runs: goal sampling, scoring helpers and short runs in small worlds."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from mapping.grid import OccupancyGrid
from mapping.mapper import Mapper
from mapping.planning.costmap import CostmapConfig, obstacle_distance_m
from mapping.planning.planner import cost_field
from mapping.types import Pose2D
from sim.autonomy_eval import (
    AutonomyEvalConfig,
    direct_gate,
    explored_share,
    reachable_free,
    run_explore,
    run_goals,
    sample_goals,
    shortest_costmap,
)
from sim.evaluate import robot_config_for
from sim.simulation import SimConfig, Simulation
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


def test_direct_gate_turns_velocity_into_track_speeds() -> None:
    sim = Simulation(SimConfig())
    gate = direct_gate(sim)
    gate.request(0.3, 0.5, True)
    left, right = gate.tick()
    half = 0.5 * 0.5 * sim.config.tracks.tread_m
    assert (left, right) == pytest.approx((0.3 - half, 0.3 + half))
    gate.request(0.3, 0.5, False)
    assert gate.tick() == (0.0, 0.0)


def test_goals_in_a_room_are_reached_without_contact() -> None:
    world = box_world(7.0, 5.0, 0.05)
    cfg = AutonomyEvalConfig(goals=3, pose_source="truth", goal_timeout_s=60.0)
    result = run_goals(SimConfig(seed=1), cfg, world=world)
    assert len(result.outcomes) == 3
    assert result.reached_share == 1.0 and result.contacts == 0
    for o in result.outcomes:
        assert o.position_error_m <= 0.2 and o.heading_error_rad <= math.radians(10)
        assert o.estimate_error_m == 0.0
    assert all(r <= 1.25 for r in result.length_ratios)
    j = result.to_json()
    assert j["failures"] == [] and j["goals"] == 3


def test_with_a_mapping_pose_source_the_controller_reaches_its_own_estimate() -> None:
    world = box_world(7.0, 5.0, 0.05)
    cfg = AutonomyEvalConfig(goals=1, pose_source="fused", goal_timeout_s=60.0)
    result = run_goals(SimConfig(seed=2), cfg, world=world)
    (o,) = result.outcomes
    assert o.state == "succeeded" and o.estimate_reached
    assert o.estimate_error_m < 0.3 and result.contacts == 0


def test_exploration_maps_a_room() -> None:
    world = box_world(8.0, 6.0, 0.05)
    cfg = AutonomyEvalConfig(pose_source="truth", explore_checkpoints_s=(10.0, 60.0))
    result = run_explore(SimConfig(seed=0), cfg, world=world)
    (t1, early), (t2, late) = result.shares
    assert (t1, t2) == (10.0, 60.0)
    assert 0.0 < early <= late and late > 0.9
    assert result.contacts == 0
    assert result.to_json()["shares"] == [[10.0, early], [60.0, late]]


def test_start_outside_the_world_is_refused() -> None:
    world = box_world(4.0, 3.0, 0.1)
    with pytest.raises(ValueError, match="outside"):
        reachable_free(world, Pose2D(-5.0, 0.0, 0.0))


def test_sim_autonomy_command(capsys: pytest.CaptureFixture[str]) -> None:
    from server.cli.main import main

    assert main(["sim-autonomy", "--json", "--goals", "1", "--pose", "truth", "--explore-minutes", "0"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == {"goals"}
    assert out["goals"]["goals"] == 1 and out["goals"]["contacts"] == 0
    assert main(["sim-autonomy", "--goals", "-1"]) == 2
    assert "must not be negative" in capsys.readouterr().err
