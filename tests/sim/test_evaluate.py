"""sim-eval: JSON shape, sane scores on a short route, metrics that can fail, determinism."""

from __future__ import annotations

from mapping.types import Pose2D
from sim.evaluate import run_eval
from sim.links import direct_links
from sim.robot import TrackParams
from sim.scoring import map_scores
from sim.simulation import SimConfig, Simulation

PERFECT = TrackParams(turn_slip=0.0, slip_walk_std=0.0, speed_noise_std_mps=0.0)


def test_short_route_scores_are_sane() -> None:
    result, mappers = run_eval(
        SimConfig(seed=3), sources=["odometry", "fused"], map_source="fused", max_sim_s=20.0
    )
    assert result.scans == 200
    assert not result.route_done
    assert 4.0 < result.distance_m < 6.5  # 0.3 m/s minus the start-up turn
    assert set(result.ate_m) == {"encoders", "encoders+compass"}
    assert all(0.0 <= v < 0.3 for v in result.ate_m.values())
    assert 0.9 <= result.precision <= 1.0
    assert 0.8 <= result.recall <= 1.0
    assert set(mappers) == {"odometry", "fused"}


def test_perfect_odometry_gives_near_zero_ate_and_a_clean_map() -> None:
    result, _ = run_eval(
        SimConfig(seed=1, tracks=PERFECT), sources=["odometry"], map_source="odometry", max_sim_s=30
    )
    assert result.ate_m["encoders"] < 0.01
    assert result.precision > 0.97


def test_with_true_poses_the_map_keeps_the_walls_it_saw() -> None:
    # The whole default route on perfect odometry: only the sensor model can lose a wall.
    # Free rays that ran past their echo (the literal out-of-range rule, d_n = 5600 mm) and
    # cleared the echo's cell left this at 0.875 recall.
    result, _ = run_eval(
        SimConfig(seed=1, tracks=PERFECT), sources=["odometry"], map_source="odometry", links=direct_links
    )
    assert result.route_done and result.ate_m["encoders"] < 0.01
    assert result.precision > 0.97 and result.recall > 0.97, (result.precision, result.recall)


def test_map_scores_drop_when_the_map_is_misplaced() -> None:
    config = SimConfig(seed=1, tracks=PERFECT)
    _, mappers = run_eval(
        config, sources=["odometry"], map_source="odometry", max_sim_s=15, links=direct_links
    )
    sim = Simulation(config)
    seen = sim.laser.true_hit_points(sim.true_pose(), 4.0)
    start_inv = sim.true_pose().inverse()
    good = map_scores(mappers["odometry"].grid, sim.world, seen, start_inv)
    shifted = map_scores(mappers["odometry"].grid, sim.world, seen, Pose2D(0.6, 0.6, 0.0).compose(start_inv))
    assert good[0] > 0.95 and good[1] > 0.8
    assert shifted[0] < 0.5 and shifted[1] < 0.5


def test_compass_fusion_beats_encoders_on_a_slipping_route() -> None:
    result, _ = run_eval(
        SimConfig(seed=0), sources=["odometry", "fused"], map_source="fused", max_sim_s=90, links=direct_links
    )
    assert result.ate_m["encoders+compass"] < result.ate_m["encoders"]


def test_same_seed_same_scores() -> None:
    a, _ = run_eval(SimConfig(seed=9), sources=["odometry"], map_source="odometry", max_sim_s=8)
    b, _ = run_eval(SimConfig(seed=9), sources=["odometry"], map_source="odometry", max_sim_s=8)
    assert a.ate_m == b.ate_m
    assert (a.precision, a.recall) == (b.precision, b.recall)
