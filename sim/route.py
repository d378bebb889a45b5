"""Scripted routes: waypoints and a follower that turns them into track speed commands.

The follower plays the operator: it sees the true pose (as a person watching the robot
would) and drives toward each waypoint, turning on the spot when the heading error is large.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mapping.types import Pose2D, wrap_angle

#: The default route through ``corridor_office_world``: east along the corridor, into the
#: office through the door, a loop round the table, back out, to the corridor's east end
#: and back west past the start (about 75 m; about 4.5 min at 0.3 m/s).
CORRIDOR_OFFICE_ROUTE: tuple[tuple[float, float], ...] = (
    (12.5, 2.2),
    (12.5, 4.6),
    (10.5, 6.0),
    (10.5, 8.5),
    (14.9, 8.5),
    (14.9, 6.4),
    (12.5, 4.6),
    (12.5, 2.2),
    (23.5, 2.2),
    (3.0, 2.2),
)


@dataclass(frozen=True, slots=True)
class FollowerParams:
    """Cruise speed, turn gain, and the heading error beyond which it turns on the spot."""

    speed_mps: float = 0.3
    turn_gain: float = 1.5
    max_turn_radps: float = 0.6
    spin_above_rad: float = math.radians(35.0)
    reach_m: float = 0.25


class RouteFollower:
    """Track commands that drive a robot through ``waypoints`` in order."""

    def __init__(
        self, waypoints: tuple[tuple[float, float], ...], tread_m: float, params: FollowerParams
    ) -> None:
        if not waypoints:
            raise ValueError("a route needs at least one waypoint")
        self.waypoints = waypoints
        self.tread_m = tread_m
        self.params = params
        self.index = 0

    @property
    def done(self) -> bool:
        return self.index >= len(self.waypoints)

    def command(self, pose: Pose2D) -> tuple[float, float]:
        """(left_mps, right_mps) for the robot at ``pose``; (0, 0) once the route is done."""
        p = self.params
        while not self.done:
            wx, wy = self.waypoints[self.index]
            if math.hypot(wx - pose.x_m, wy - pose.y_m) > p.reach_m:
                break
            self.index += 1
        if self.done:
            return 0.0, 0.0
        wx, wy = self.waypoints[self.index]
        err = wrap_angle(math.atan2(wy - pose.y_m, wx - pose.x_m) - pose.theta_rad)
        omega = max(-p.max_turn_radps, min(p.max_turn_radps, p.turn_gain * err))
        v = 0.0 if abs(err) > p.spin_above_rad else p.speed_mps * math.cos(err)
        half = 0.5 * omega * self.tread_m
        return v - half, v + half
