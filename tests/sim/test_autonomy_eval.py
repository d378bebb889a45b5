"""The scripted autonomy runs: goal sampling, scoring helpers and short runs in small worlds."""

from __future__ import annotations

import json
import math

import pytest

from sim.autonomy_eval import AutonomyEvalConfig, direct_gate, run_explore, run_goals
from sim.simulation import SimConfig, Simulation
from sim.world import box_world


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


def test_sim_autonomy_command(capsys: pytest.CaptureFixture[str]) -> None:
    from server.cli.main import main

    assert main(["sim-autonomy", "--json", "--goals", "1", "--pose", "truth", "--explore-minutes", "0"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == {"goals"}
    assert out["goals"]["goals"] == 1 and out["goals"]["contacts"] == 0
    assert main(["sim-autonomy", "--goals", "-1"]) == 2
    assert "must not be negative" in capsys.readouterr().err
