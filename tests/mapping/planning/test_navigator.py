"""The navigator's state machine, on an injected clock, closed over a kinematic robot."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mapping.kinematics import KinematicsConfig, arc_step, body_velocity
from mapping.planning.costmap import Costmap, CostmapConfig, build_costmap
from mapping.planning.navigator import Goal, NavCommand, Navigator, NavigatorConfig
from mapping.types import Pose2D, wrap_angle

RES = 0.1
DT_NS = 50_000_000
KIN = KinematicsConfig(body_width_m=0.5, track_width_m=0.1, slip_left=0.03, slip_right=0.05)


class Clock:
    def __init__(self) -> None:
        self.ns = 0

    def __call__(self) -> int:
        return self.ns


class Robot:
    """A kinematic robot with slip, a navigator and a clock, stepped together."""

    def __init__(self, pose: Pose2D, config: NavigatorConfig | None = None) -> None:
        self.clock = Clock()
        self.nav = Navigator(config, self.clock, KIN)
        self.pose = pose
        self.last = NavCommand(0.0, 0.0, False)

    def step(self, costmap: Costmap, scan: np.ndarray | None = None) -> NavCommand:
        cmd = self.nav.update(self.pose, costmap, scan)
        half = 0.5 * KIN.effective_tread_m
        v, w = body_velocity(
            cmd.linear_mps - cmd.angular_radps * half, cmd.linear_mps + cmd.angular_radps * half, KIN
        )
        self.pose = arc_step(self.pose, v * DT_NS * 1e-9, w * DT_NS * 1e-9)
        self.clock.ns += DT_NS
        self.last = cmd
        return cmd

    def run(self, costmap: Costmap, steps: int = 3000) -> None:
        for _ in range(steps):
            self.step(costmap)
            if self.nav.status.state not in ("active", "blocked"):
                return


def room(h: int = 60, w: int = 100, unknown_from_col: int | None = None) -> np.ndarray:
    occ = np.zeros((h, w), dtype=np.int8)
    occ[0, :] = occ[-1, :] = 100
    occ[:, 0] = occ[:, -1] = 100
    if unknown_from_col is not None:
        occ[1:-1, unknown_from_col:-1] = -1
    return occ


def costmap(occ: np.ndarray, version: int = 0, **cfg: object) -> Costmap:
    return build_costmap(occ, RES, 0.0, 0.0, CostmapConfig(**cfg), version=version)  # type: ignore[arg-type]


def test_idle_answers_zero() -> None:
    r = Robot(Pose2D(2.0, 3.0, 0.0))
    assert r.step(costmap(room())) == NavCommand(0.0, 0.0, False)
    assert r.nav.status.state == r.nav.state == "idle" and r.nav.status.mode == "none"


def test_go_to_reaches_the_goal_pose_and_succeeds() -> None:
    r = Robot(Pose2D(2.0, 3.0, 0.0))
    r.nav.go_to(Goal(7.5, 1.5, math.pi / 2))
    assert r.nav.status.state == "active"
    cm = costmap(room())
    r.step(cm)
    assert r.nav.status.path and r.nav.status.remaining_m > 5.0
    r.run(cm)
    st = r.nav.status
    assert st.state == "succeeded" and st.goals_reached == 1 and st.path == ()
    assert math.hypot(r.pose.x_m - 7.5, r.pose.y_m - 1.5) < 0.15
    assert abs(wrap_angle(r.pose.theta_rad - math.pi / 2)) < math.radians(6)
    assert r.step(cm) == NavCommand(0.0, 0.0, False)


def test_pause_resume_cancel_and_preempt() -> None:
    r = Robot(Pose2D(2.0, 3.0, 0.0))
    cm = costmap(room())
    r.nav.go_to(Goal(8.0, 3.0))
    for _ in range(20):
        r.step(cm)
    assert r.last.driving and r.last.linear_mps > 0
    r.nav.pause()
    assert r.nav.status.state == "paused" and r.nav.status.reason == "paused by the operator"
    assert r.step(cm) == NavCommand(0.0, 0.0, False)
    assert r.nav.status.path  # the path is still shown while paused
    r.nav.resume()
    r.step(cm)
    assert r.nav.status.state == "active" and r.last.driving
    r.nav.cancel()
    assert r.nav.status.state == "cancelled" and r.nav.status.reason == "cancelled by the operator"
    assert not r.step(cm).driving
    r.nav.go_to(Goal(8.0, 3.0))
    r.step(cm)
    r.nav.preempt("teleop input")
    st = r.nav.status
    assert (st.state, st.reason) == ("cancelled", "pre-empted: teleop input")
    assert not r.step(cm).driving
    r.nav.resume()  # nothing to resume after a pre-emption
    assert r.nav.status.state == "cancelled"


def test_no_path_is_blocked_with_the_reason_then_fails() -> None:
    cfg = NavigatorConfig(give_up_s=5.0)
    r = Robot(Pose2D(2.0, 3.0, 0.0), cfg)
    cm = costmap(room(unknown_from_col=50), unknown="forbidden")
    r.nav.go_to(Goal(8.0, 3.0))  # 3 m into unknown space
    r.step(cm)
    st = r.nav.status
    assert (st.state, st.reason) == ("blocked", "no path: goal in unknown space")
    assert not r.last.driving
    r.run(cm, steps=200)
    st = r.nav.status
    assert (st.state, st.reason) == ("failed", "no path: goal in unknown space")
    assert r.clock.ns >= 5 * 10**9


def test_a_goal_next_to_a_wall_is_approached_then_reported() -> None:
    cfg = NavigatorConfig(give_up_s=3.0)
    r = Robot(Pose2D(2.0, 3.0, 0.0), cfg)
    cm = costmap(room())
    r.nav.go_to(Goal(6.0, 0.2))  # 0.15 m from the wall's cell centres: inside the lethal zone
    r.step(cm)
    st = r.nav.status
    assert st.state == "active" and st.reason == "approaching: no path: goal too close to an obstacle"
    r.run(cm)
    st = r.nav.status
    assert (st.state, st.reason) == ("failed", "no path: goal too close to an obstacle")
    # As close as the body fits: the controller checks the 1 m x 0.5 m rectangle against the
    # map's walls too, so the front stops short of the wall (the centre cannot get 0.15 m
    # from it at any heading but along it).
    assert math.hypot(r.pose.x_m - 6.0, r.pose.y_m - 0.2) < 0.65


def test_an_obstacle_in_the_scan_blocks_with_a_reason() -> None:
    r = Robot(Pose2D(2.0, 3.0, 0.0))
    cm = costmap(room())
    r.nav.go_to(Goal(8.0, 3.0))
    wall = np.column_stack((np.full(41, 2.9), np.linspace(1.0, 5.0, 41)))
    for _ in range(40):
        r.step(cm, wall)
    st = r.nav.status
    assert (st.state, st.reason) == ("blocked", "blocked by obstacle")
    assert not r.last.driving and r.pose.x_m + 0.5 < 2.9


def test_replans_when_the_map_changes_under_the_path() -> None:
    r = Robot(Pose2D(2.0, 3.0, 0.0))
    r.nav.go_to(Goal(8.0, 3.0))
    r.step(costmap(room(), version=1))
    assert min(y for _, y in r.nav.status.path) > 2.9  # straight along y = 3
    occ = room()
    occ[15:60, 50] = 100  # a wall across the straight path, open at the bottom
    walled = costmap(occ, version=2)
    r.step(walled)
    path = np.array(r.nav.status.path)
    assert path[:, 1].min() < 1.5  # the new path goes round the wall's open end
    r.run(walled)
    assert r.nav.status.state == "succeeded"


def test_waypoints_add_reorder_delete_and_run_in_order() -> None:
    r = Robot(Pose2D(2.0, 3.0, 0.0))
    nav = r.nav
    a, b, c, d = Goal(4.0, 3.0), Goal(7.0, 4.5), Goal(7.0, 1.5), Goal(9.0, 5.0)
    nav.add_waypoint(a)
    nav.add_waypoint(c)
    nav.add_waypoint(b, index=1)
    nav.add_waypoint(d)
    assert nav.status.waypoints == (a, b, c, d)
    nav.move_waypoint(2, 1)
    assert nav.status.waypoints == (a, c, b, d)
    nav.delete_waypoint(3)
    assert nav.status.waypoints == (a, c, b)
    with pytest.raises(IndexError):
        nav.delete_waypoint(3)
    with pytest.raises(IndexError):
        nav.move_waypoint(0, 5)
    with pytest.raises(IndexError):
        nav.add_waypoint(a, index=9)
    cm = costmap(room())
    nav.run_waypoints()
    visited = []
    for _ in range(6000):
        i = nav.status.waypoint_index
        r.step(cm)
        if nav.status.waypoint_index != i:
            visited.append((round(r.pose.x_m, 1), round(r.pose.y_m, 1)))
        if nav.status.state != "active":
            break
    st = nav.status
    assert st.state == "succeeded" and st.goals_reached == 3
    assert np.allclose([(g.x_m, g.y_m) for g in (a, c, b)], visited, atol=0.15)


def test_editing_a_running_list_and_preempting_it_with_a_goal() -> None:
    r = Robot(Pose2D(2.0, 3.0, 0.0))
    nav = r.nav
    with pytest.raises(ValueError, match="empty"):
        nav.run_waypoints()
    for x in (4.0, 6.0, 8.0):
        nav.add_waypoint(Goal(x, 3.0))
    nav.run_waypoints()
    cm = costmap(room())
    r.step(cm)
    nav.add_waypoint(Goal(3.0, 2.0), index=0)  # before the current one: the index follows
    assert nav.status.waypoint_index == 1 and nav.status.goal == Goal(4.0, 3.0)
    nav.delete_waypoint(1)  # the current one: drive to the next
    assert nav.status.goal == Goal(6.0, 3.0) and nav.status.state == "active"
    nav.go_to(Goal(2.0, 4.5))
    assert nav.status.mode == "goal" and nav.status.goal == Goal(2.0, 4.5)
    nav.clear_waypoints()
    assert nav.status.waypoints == () and nav.status.state == "active"


def test_replacing_the_whole_list_keeps_a_running_list_on_its_position() -> None:
    r = Robot(Pose2D(2.0, 3.0, 0.0))
    nav = r.nav
    a, b, c = Goal(4.0, 3.0), Goal(6.0, 3.0), Goal(8.0, 3.0)
    nav.set_waypoints([a, b])  # not running: just the list
    assert nav.status.waypoints == (a, b) and nav.status.state == "idle"
    nav.run_waypoints()
    cm = costmap(room())
    while nav.status.waypoint_index == 0:
        r.step(cm)
    assert nav.status.goal == b
    nav.set_waypoints([a, c, b])  # reordered by the console: position 1 is now c
    assert nav.status.goal == c and nav.status.state == "active"
    nav.set_waypoints([a])  # shorter than the position: the list is done
    assert nav.status.state == "succeeded" and nav.status.reason == "waypoint list done"
    assert nav.status.waypoints == (a,)


def _visible(truth: np.ndarray, pose: Pose2D, radius_m: float) -> np.ndarray:
    """Cells within ``radius_m`` of the robot with a clear line of sight (a toy laser)."""
    h, w = truth.shape
    rr, cc = np.mgrid[0:h, 0:w]
    cx, cy = pose.x_m / RES - 0.5, pose.y_m / RES - 0.5
    near = np.hypot(cc - cx, rr - cy) * RES <= radius_m
    rows, cols = np.nonzero(near)
    seen = np.zeros_like(truth, dtype=bool)
    t = np.linspace(0.0, 1.0, 40)[:, None]
    xs = np.rint(cx + t * (cols - cx)).astype(int)
    ys = np.rint(cy + t * (rows - cy)).astype(int)
    blocked = truth[ys, xs] & ~((ys == rows) & (xs == cols))
    ok = ~blocked.any(axis=0)
    seen[rows[ok], cols[ok]] = True
    return seen


def test_explore_maps_two_rooms_until_no_frontier_is_left() -> None:
    truth = np.zeros((50, 120), dtype=bool)
    truth[0, :] = truth[-1, :] = truth[:, 0] = truth[:, -1] = True
    truth[:, 60] = True
    truth[20:34, 60] = False  # a 1.4 m door between the rooms
    known = np.zeros_like(truth)
    r = Robot(Pose2D(2.0, 2.5, 0.0), NavigatorConfig(return_home=True))
    r.nav.explore()
    cm = None
    for k in range(8000):
        if k % 10 == 0:
            known |= _visible(truth, r.pose, 3.0)
            occ = np.where(known, np.where(truth, 100, 0), -1).astype(np.int8)
            cm = build_costmap(occ, RES, 0.0, 0.0, version=k)
        assert cm is not None
        r.step(cm)
        if r.nav.status.state not in ("active", "blocked"):
            break
    st = r.nav.status
    assert (st.state, st.reason) == ("succeeded", "exploration done, back at the start")
    free = ~truth
    free[0, :] = free[-1, :] = False
    assert known[free].mean() > 0.97
    assert math.hypot(r.pose.x_m - 2.0, r.pose.y_m - 2.5) < 0.15
