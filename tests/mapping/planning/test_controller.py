"""The track controller in a kinematic simulation with slip (mapping.kinematics)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from mapping.kinematics import KinematicsConfig, arc_step, body_velocity
from mapping.planning.controller import (
    ControllerConfig,
    ControlOutput,
    PathTracker,
    compensate_slip,
    footprint_hits,
)
from mapping.types import Pose2D, wrap_angle

KIN = KinematicsConfig(body_width_m=0.5, track_width_m=0.1, slip_left=0.04, slip_right=0.08)
DT = 0.05


def drive(
    tracker: PathTracker, pose: Pose2D, steps: int = 2000, scan: np.ndarray | None = None
) -> tuple[Pose2D, list[ControlOutput], list[Pose2D]]:
    """Close the loop: the request becomes theoretical track speeds through the tread
    (as the safety supervisor does), the ground moves the body with the slip rates."""
    outs, poses = [], [pose]
    half = 0.5 * KIN.effective_tread_m
    for _ in range(steps):
        out = tracker.step(pose, scan, DT)
        outs.append(out)
        if out.status in ("arrived", "blocked"):
            break
        v, w = body_velocity(
            out.linear_mps - out.angular_radps * half, out.linear_mps + out.angular_radps * half, KIN
        )
        pose = arc_step(pose, v * DT, w * DT)
        poses.append(pose)
    return pose, outs, poses


def cross_track(path: np.ndarray, p: Pose2D) -> float:
    return float(np.min(np.hypot(path[:, 0] - p.x_m, path[:, 1] - p.y_m)))


@given(v=st.floats(-0.5, 0.5), w=st.floats(-1.0, 1.0))
def test_slip_compensation_inverts_the_body_model(v: float, w: float) -> None:
    cv, cw = compensate_slip(v, w, KIN)
    half = 0.5 * KIN.effective_tread_m
    bv, bw = body_velocity(cv - cw * half, cv + cw * half, KIN)
    assert bv == pytest.approx(v, abs=1e-9) and bw == pytest.approx(w, abs=1e-9)


def test_converges_on_a_straight_path_from_an_offset_start() -> None:
    path = np.column_stack((np.linspace(0.0, 6.0, 61), np.zeros(61)))
    tracker = PathTracker(ControllerConfig(), KIN)
    tracker.set_path(path, 0.0)
    end, outs, poses = drive(tracker, Pose2D(0.0, 0.4, math.radians(25.0)))
    assert outs[-1].status == "arrived"
    assert math.hypot(end.x_m - 6.0, end.y_m) <= 0.1
    assert abs(wrap_angle(end.theta_rad)) <= math.radians(5.0)
    # Converged: the second half of the run stays within 5 cm of the line.
    assert max(cross_track(path, p) for p in poses[len(poses) // 2 :]) < 0.05


def test_converges_on_a_curved_path_and_turns_to_the_goal_heading() -> None:
    th = np.linspace(0.0, math.pi, 120)
    path = np.column_stack((2.0 * np.sin(th), 2.0 - 2.0 * np.cos(th)))  # a half circle, r = 2 m
    tracker = PathTracker(ControllerConfig(), KIN)
    tracker.set_path(path, -math.pi / 2)
    end, outs, poses = drive(tracker, Pose2D(0.0, 0.0, 0.0))
    assert outs[-1].status == "arrived"
    assert math.hypot(end.x_m, end.y_m - 4.0) <= 0.1
    assert abs(wrap_angle(end.theta_rad + math.pi / 2)) <= math.radians(5.0)
    assert max(cross_track(path, p) for p in poses) < 0.15
    assert any(o.status == "rotating" for o in outs)  # the final turn on the spot


def test_limits_hold_at_every_step() -> None:
    cfg = ControllerConfig(max_linear_mps=0.3, max_angular_radps=0.6, max_track_mps=0.35)
    path = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.5], [-1.0, 1.5]])
    tracker = PathTracker(cfg, None)  # no slip compensation: the request is the body command
    tracker.set_path(np.vstack([np.linspace(path[i], path[i + 1], 30) for i in range(3)]), None)
    _, outs, _ = drive(tracker, Pose2D(0.0, 0.0, 0.0))
    assert outs[-1].status == "arrived"
    v = np.array([o.linear_mps for o in outs])
    w = np.array([o.angular_radps for o in outs])
    assert np.abs(v).max() <= 0.3 + 1e-9 and np.abs(w).max() <= 0.6 + 1e-9
    assert (np.abs(v) + 0.5 * np.abs(w) * cfg.width_m).max() <= 0.35 + 1e-9
    # Speeding up (and turning faster) is ramped; slowing down may be immediate.
    assert np.diff(np.abs(v)).max() <= cfg.max_linear_accel_mps2 * DT + 1e-9
    assert np.diff(np.abs(w)).max() <= cfg.max_angular_accel_radps2 * DT + 1e-9


def test_stops_before_an_obstacle_on_the_path_and_says_why() -> None:
    path = np.column_stack((np.linspace(0.0, 5.0, 51), np.zeros(51)))
    wall = np.column_stack((np.full(21, 2.0), np.linspace(-1.0, 1.0, 21)))  # across the path
    tracker = PathTracker(ControllerConfig(), KIN)
    tracker.set_path(path, None)
    end, outs, _ = drive(tracker, Pose2D(0.0, 0.0, 0.0), scan=wall)
    assert outs[-1].status == "blocked" and outs[-1].reason == "blocked by obstacle"
    assert (outs[-1].linear_mps, outs[-1].angular_radps) == (0.0, 0.0)
    assert end.x_m + 0.5 < 2.0  # the body's front never reached the wall


def test_idle_without_a_path() -> None:
    out = PathTracker().step(Pose2D(0.0, 0.0, 0.0), None, DT)
    assert (out.status, out.linear_mps, out.angular_radps) == ("idle", 0.0, 0.0)


def test_footprint_hits() -> None:
    pts = np.array([[0.45, 0.2]])
    assert footprint_hits(pts, 0.0, 0.0, 0.0, 0.5, 0.25)
    assert not footprint_hits(pts, 0.0, 0.0, math.pi / 2, 0.5, 0.25)
    assert not footprint_hits(np.zeros((0, 2)), 0.0, 0.0, 0.0, 0.5, 0.25)


def test_bad_config_is_refused() -> None:
    with pytest.raises(ValueError, match="lookahead_m"):
        ControllerConfig(lookahead_m=0.0)
    with pytest.raises(ValueError, match="at least one point"):
        PathTracker().set_path(np.zeros((0, 2)), None)


def _turn_next_to() -> PathTracker:
    """A tracker at the origin, heading +x, asked to turn on the spot to +90 degrees."""
    t = PathTracker(ControllerConfig())
    t.set_path([(0.0, 0.0)], math.pi / 2)
    return t


def test_map_cells_behind_the_body_block_a_turn_the_scan_cannot_see() -> None:
    # A wall 0.52 m behind the centre: the rear corners (0.56 m out) sweep into it on a turn.
    wall = np.column_stack((np.full(21, -0.52), np.linspace(-0.5, 0.5, 21)))
    pose = Pose2D(0.0, 0.0, 0.0)
    blind = _turn_next_to().step(pose, np.zeros((0, 2)), 0.1)  # the scan sees nothing there
    assert blind.status == "rotating" and blind.angular_radps != 0.0
    seen = _turn_next_to().step(pose, np.zeros((0, 2)), 0.1, map_world=wall)
    assert seen.angular_radps == 0.0  # no turn; it creeps forward, away from the wall
    assert seen.linear_mps > 0.0


def test_map_cells_in_front_and_inside_the_body_are_left_to_the_scan() -> None:
    pose = Pose2D(0.0, 0.0, 0.0)
    front = np.column_stack((np.full(21, 0.58), np.linspace(-0.5, 0.5, 21)))  # seen by the laser
    inside = np.array([[-0.3, 0.0], [-0.45, 0.2]])  # a mapping error under the body
    out = _turn_next_to().step(pose, np.zeros((0, 2)), 0.1, map_world=np.concatenate((front, inside)))
    assert out.status == "rotating" and out.angular_radps > 0.0


def test_at_the_goal_with_no_room_it_backs_off_a_bounded_distance() -> None:
    # Goal 0.1 m ahead; a post 0.06 m in front of the body and two beside its front corners
    # block the last bit and any turn: it backs off (backoff_m), then tries again.
    cfg = ControllerConfig()
    t = PathTracker(cfg)
    t.set_path([(0.0, 0.0), (0.1, 0.0)], math.pi / 2)
    posts = np.array([[0.60, 0.0], [0.40, 0.45], [0.40, -0.45]])
    x = 0.0
    backing = []
    for _ in range(60):
        out = t.step(Pose2D(x, 0.0, 0.0), posts, 0.1)
        backing.append(out.linear_mps < 0.0)
        if not backing[-1]:
            break
        assert out.angular_radps == 0.0
        x += out.linear_mps * 0.1
    assert backing[0] and not backing[-1]
    assert -cfg.backoff_m - 0.02 <= x <= -cfg.backoff_m + 0.01  # plus the step that started it
