"""The navigator: goals, a waypoint list and frontier exploration as one state machine.

Pure and clock-injected (``clock() -> ns``): the runtime calls the operator verbs as
requests arrive and ``update(pose, costmap, scan)`` every control period, then hands the
returned velocity request to the safety supervisor like a teleop request. Planning runs
inside ``update`` (tens of milliseconds on a large map), so the runtime calls it off the
event loop.

States: ``idle`` (nothing to do), ``active`` (driving a mission), ``paused``, ``blocked``
(a mission is on but the robot cannot move; ``reason`` says why, and it keeps retrying),
and the ends ``succeeded``, ``failed``, ``cancelled`` (a new mission starts from any of
them). Missions: ``goal`` (one pose), ``waypoints`` (the list, in order), ``explore``
(frontiers until none is reachable, then optionally back to the start).

Any teleop input, Esc or the e-stop calls ``preempt``: the mission is cancelled at once with
the reason, and the next ``update`` answers zero.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy.typing as npt

from mapping.kinematics import KinematicsConfig
from mapping.planning.controller import PathTracker
from mapping.planning.costmap import Costmap
from mapping.planning.frontiers import choose_frontier, find_frontiers
from mapping.planning.local_obstacles import map_obstacles
from mapping.planning.nav_types import NS, Goal, Mode, NavCommand, NavigatorConfig, NavStatus, State
from mapping.planning.planner import Plan, first_blocked, nearest_passable, plan, polyline_length_m
from mapping.types import Pose2D

__all__ = ["Goal", "Mode", "NavCommand", "NavStatus", "Navigator", "NavigatorConfig", "State"]


_STOP = NavCommand(0.0, 0.0, False)
#: States in which a mission is on.
_ON = ("active", "blocked", "paused")


class Navigator:
    """Goal / waypoint / exploration state machine (see the module docstring)."""

    def __init__(
        self,
        config: NavigatorConfig | None,
        clock: Callable[[], int],
        kinematics: KinematicsConfig | None = None,
    ) -> None:
        self.config = config if config is not None else NavigatorConfig()
        self._clock = clock
        self._tracker = PathTracker(self.config.controller, kinematics)
        self._state: State = "idle"
        self._mode: Mode = "none"
        self._goal: Goal | None = None
        self._waypoints: list[Goal] = []
        self._wp_index = 0
        self._reason: str | None = None
        self._since = clock()
        self._plan: Plan | None = None
        self._plan_version = -1
        self._planned_ns = 0
        self._blocked_since: int | None = None
        self._last_update: int | None = None
        self._home: Goal | None = None
        self._failed_frontiers: list[tuple[float, float]] = []
        self._goals_reached = 0
        self._return_home = self.config.return_home
        self._no_frontier_since: int | None = None
        self._approaching = False
        self._approach_done = False

    # --- operator verbs -------------------------------------------------------------------

    def go_to(self, goal: Goal) -> None:
        """Start (or pre-empt the current mission with) a single goal."""
        self._start("goal", goal)

    def add_waypoint(self, goal: Goal, index: int | None = None) -> None:
        """Insert a waypoint (at the end by default); a running list picks it up."""
        i = len(self._waypoints) if index is None else index
        if not 0 <= i <= len(self._waypoints):
            raise IndexError(f"waypoint index {i} outside 0..{len(self._waypoints)}")
        self._waypoints.insert(i, goal)
        if self._running("waypoints") and i <= self._wp_index:
            self._wp_index += 1

    def move_waypoint(self, src: int, dst: int) -> None:
        """Reorder: the waypoint at ``src`` moves to ``dst``."""
        n = len(self._waypoints)
        if not (0 <= src < n and 0 <= dst < n):
            raise IndexError(f"waypoint indices must be within 0..{n - 1}, got {src} -> {dst}")
        running = self._running("waypoints")
        current = self._waypoints[self._wp_index] if running and self._wp_index < n else None
        wp = self._waypoints.pop(src)
        self._waypoints.insert(dst, wp)
        if current is not None:
            self._wp_index = next(i for i, w in enumerate(self._waypoints) if w is current)
            self._new_goal(self._waypoints[self._wp_index])

    def delete_waypoint(self, index: int) -> None:
        n = len(self._waypoints)
        if not 0 <= index < n:
            raise IndexError(f"waypoint index {index} outside 0..{n - 1}")
        running = self._running("waypoints")
        del self._waypoints[index]
        if not running:
            return
        if index < self._wp_index:
            self._wp_index -= 1
        elif index == self._wp_index:
            if self._wp_index >= len(self._waypoints):
                self._finish("succeeded", "waypoint list done")
            else:
                self._new_goal(self._waypoints[self._wp_index])

    def set_waypoints(self, goals: Sequence[Goal]) -> None:
        """Replace the whole list. A running list carries on toward the entry now at the
        position it was heading to, and is done when the new list is shorter than that."""
        running = self._running("waypoints")
        self._waypoints = list(goals)
        if not running:
            return
        if self._wp_index >= len(self._waypoints):
            self._finish("succeeded", "waypoint list done")
        else:
            self._new_goal(self._waypoints[self._wp_index])

    def clear_waypoints(self) -> None:
        if self._running("waypoints"):
            self._finish("cancelled", "waypoint list cleared")
        self._waypoints.clear()

    def run_waypoints(self) -> None:
        """Drive the waypoint list from its first entry."""
        if not self._waypoints:
            raise ValueError("the waypoint list is empty")
        self._wp_index = 0
        self._start("waypoints", self._waypoints[0])

    def explore(self, return_home: bool | None = None) -> None:
        """Drive to frontiers until none is reachable (then home if asked)."""
        self._failed_frontiers.clear()
        self._no_frontier_since = None
        self._start("explore", None)
        self._return_home = self.config.return_home if return_home is None else return_home

    def pause(self) -> None:
        if self._state in ("active", "blocked"):
            self._set("paused", "paused by the operator")

    def resume(self) -> None:
        if self._state == "paused":
            self._set("active", None)
            self._invalidate_plan()

    def cancel(self, reason: str = "cancelled by the operator") -> None:
        if self._state in _ON:
            self._finish("cancelled", reason)

    def preempt(self, reason: str) -> None:
        """Teleop input, Esc, the e-stop or a lost lease: stop the mission at once."""
        self.cancel(f"pre-empted: {reason}")

    # --- status ---------------------------------------------------------------------------

    @property
    def state(self) -> State:
        """The state alone (cheap; ``status`` copies the path)."""
        return self._state

    @property
    def status(self) -> NavStatus:
        path: tuple[tuple[float, float], ...] = ()
        if self._plan is not None and self._plan.path is not None and self._state in _ON:
            i = self._tracker.progress_index
            path = tuple((float(x), float(y)) for x, y in self._plan.path[i:])
        remaining = polyline_length_m(path)
        return NavStatus(
            self._state,
            self._mode,
            self._goal,
            tuple(self._waypoints),
            self._wp_index,
            path,
            float(remaining),
            self._reason,
            self._since,
            self._goals_reached,
        )

    # --- the control period ---------------------------------------------------------------

    def update(self, pose: Pose2D, costmap: Costmap, scan_world: npt.ArrayLike | None = None) -> NavCommand:
        """One control period: (re)plan when needed, track the path, advance the mission."""
        now = self._clock()
        dt_s = 0.0 if self._last_update is None else max(0.0, min(0.5, (now - self._last_update) / NS))
        self._last_update = now
        if self._state not in ("active", "blocked"):
            self._tracker.clear()
            return _STOP
        if self._home is None:
            self._home = Goal(pose.x_m, pose.y_m, pose.theta_rad)
        if self._goal is None and self._mode == "explore" and not self._next_frontier(pose, costmap):
            return _STOP
        if self._need_plan(now, costmap) and not self._replan(pose, costmap, now):
            return self._blocked_tick(now, pose, costmap)
        if self._plan is None:
            return self._blocked_tick(now, pose, costmap)
        out = self._tracker.step(pose, scan_world, dt_s, map_obstacles(costmap, pose.x_m, pose.y_m))
        if self._approaching and (out.status == "arrived" or out.status == "blocked"):
            # The approach to a blocked goal ends where the body stops fitting, too.
            self._approaching = False
            self._approach_done = True
            self._invalidate_plan()
            return _STOP
        if out.status == "arrived":
            self._arrived(pose, costmap)
            return _STOP
        if out.status == "blocked":
            self._reason_blocked(now, out.reason or "blocked")
            if (
                self._blocked_since is not None
                and now - self._blocked_since >= self.config.blocked_replan_s * NS
            ):
                self._invalidate_plan()
            return self._blocked_tick(now, pose, costmap, planned=True)
        if self._state == "blocked":
            self._set("active", None)
        self._blocked_since = None
        if (
            self._mode == "explore"
            and now - self._planned_ns >= self.config.explore_reselect_s * NS
            and self._goal is not None
            and not self._still_frontier(costmap, self._goal)
        ):
            self._goal = None  # the frontier got mapped on the way: pick the next one
        return NavCommand(out.linear_mps, out.angular_radps, True)

    # --- internals ------------------------------------------------------------------------

    def _running(self, mode: Mode) -> bool:
        return self._mode == mode and self._state in _ON

    def _start(self, mode: Mode, goal: Goal | None) -> None:
        self._mode = mode
        self._goal = goal
        self._home = None
        self._goals_reached = 0
        self._blocked_since = None
        self._invalidate_plan()
        self._tracker.clear()
        self._set("active", None)

    def _new_goal(self, goal: Goal | None) -> None:
        self._goal = goal
        self._approaching = self._approach_done = False
        self._blocked_since = None
        self._invalidate_plan()
        if self._state == "blocked":
            self._set("active", None)

    def _invalidate_plan(self) -> None:
        self._plan = None
        self._plan_version = -1

    def _set(self, state: State, reason: str | None) -> None:
        if state != self._state or reason != self._reason:
            self._since = self._clock()
        self._state = state
        self._reason = reason

    def _finish(self, state: State, reason: str | None) -> None:
        self._tracker.clear()
        self._plan = None
        self._set(state, reason)

    def _need_plan(self, now: int, costmap: Costmap) -> bool:
        if self._plan is None or self._plan.path is None:
            # While blocked, retry at the blocked replan period, not every control period.
            return self._state != "blocked" or now - self._planned_ns >= self.config.blocked_replan_s * NS
        if costmap.version != self._plan_version:
            self._plan_version = costmap.version
            start = min(self._tracker.progress_index + 1, len(self._plan.path) - 1)
            if first_blocked(costmap, self._plan.path, start) is not None:
                return True
        return now - self._planned_ns >= self.config.replan_period_s * NS

    def _replan(self, pose: Pose2D, costmap: Costmap, now: int) -> bool:
        assert self._goal is not None
        start = (pose.x_m, pose.y_m)
        result = plan(costmap, start, (self._goal.x_m, self._goal.y_m))
        self._planned_ns = now
        heading = self._goal.theta_rad
        self._approaching = False
        if not result.ok:
            reason = result.reason or "no path"
            near = None
            if not self._approach_done:
                near = nearest_passable(
                    costmap, (self._goal.x_m, self._goal.y_m), self.config.approach_radius_m
                )
            approach = plan(costmap, start, near) if near is not None else None
            if approach is None or not approach.ok:
                self._plan = None
                self._tracker.clear()
                self._reason_blocked(now, reason)
                return False
            # The goal itself is blocked (often by a cell seen once from afar): drive as
            # close as the map allows and look again from there.
            result, heading, self._approaching = approach, None, True
            self._set("active", f"approaching: {reason}")
        else:
            self._approach_done = False
            if self._state == "active" and self._reason is not None:
                self._set("active", None)
        assert result.path is not None
        self._plan = result
        self._plan_version = costmap.version
        self._tracker.set_path(result.path, heading)
        return True

    def _reason_blocked(self, now: int, reason: str) -> None:
        if self._blocked_since is None:
            self._blocked_since = now
        self._set("blocked", reason)

    def _blocked_tick(self, now: int, pose: Pose2D, costmap: Costmap, planned: bool = False) -> NavCommand:
        since = self._blocked_since if self._blocked_since is not None else now
        if now - since >= self.config.give_up_s * NS:
            if self._mode == "explore" and self._goal is not None:
                self._failed_frontiers.append((self._goal.x_m, self._goal.y_m))
                self._new_goal(None)
            else:
                self._finish("failed", self._reason)
        return _STOP

    def _arrived(self, pose: Pose2D, costmap: Costmap) -> None:
        self._goals_reached += 1
        self._tracker.clear()
        if self._mode == "goal":
            self._finish("succeeded", None)
        elif self._mode == "waypoints":
            self._wp_index += 1
            if self._wp_index >= len(self._waypoints):
                self._finish("succeeded", None)
            else:
                self._new_goal(self._waypoints[self._wp_index])
        elif self._mode == "explore":
            self._new_goal(None)
        elif self._mode == "return":
            self._finish("succeeded", "exploration done, back at the start")

    def _next_frontier(self, pose: Pose2D, costmap: Costmap) -> bool:
        frontiers = find_frontiers(costmap, (pose.x_m, pose.y_m), min_cells=self.config.frontier_min_cells)
        choice = choose_frontier(frontiers, avoid_xy=self._failed_frontiers)
        if choice is not None:
            self._no_frontier_since = None
            self._set("active", None)
            self._new_goal(Goal(*choice.goal_xy))
            return True
        now = self._clock()
        if self._no_frontier_since is None:
            self._no_frontier_since = now
        if now - self._no_frontier_since < self.config.explore_settle_s * NS:
            self._set("active", "looking for frontiers")
            return False
        if self._return_home and self._home is not None:
            self._mode = "return"
            self._new_goal(self._home)
            return True
        self._finish("succeeded", "exploration done: no reachable frontier left")
        return False

    @staticmethod
    def _still_frontier(costmap: Costmap, goal: Goal) -> bool:
        cell = costmap.world_to_cell(goal.x_m, goal.y_m)
        if cell is None:
            return False
        c, r = cell
        r0, r1 = max(0, r - 2), min(costmap.height, r + 3)
        c0, c1 = max(0, c - 2), min(costmap.width, c + 3)
        return bool(costmap.unknown[r0:r1, c0:c1].any())
