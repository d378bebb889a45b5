"""Value types of the navigator: goals, its configuration, status and command.

See :mod:`mapping.planning.navigator` for the state machine they describe.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from mapping.planning.controller import ControllerConfig

State = Literal["idle", "active", "paused", "blocked", "succeeded", "failed", "cancelled"]
Mode = Literal["none", "goal", "waypoints", "explore", "return"]
NS = 1_000_000_000


@dataclass(frozen=True, slots=True)
class Goal:
    """A target position (m) and optional final heading (rad; None = any)."""

    x_m: float
    y_m: float
    theta_rad: float | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.x_m) and math.isfinite(self.y_m)):
            raise ValueError(f"goal position must be finite, got ({self.x_m}, {self.y_m})")
        if self.theta_rad is not None and not math.isfinite(self.theta_rad):
            raise ValueError(f"goal heading must be finite or None, got {self.theta_rad}")


@dataclass(frozen=True, slots=True)
class NavigatorConfig:
    """Timing of replanning and giving up (seconds)."""

    replan_period_s: float = 3.0
    #: How long a blocked robot waits before replanning around what blocks it.
    blocked_replan_s: float = 1.0
    #: How long a mission may stay blocked before it fails (explore: skip that frontier).
    give_up_s: float = 20.0
    explore_reselect_s: float = 4.0
    #: Exploration ends only after no reachable frontier has been found for this long (the
    #: first scans may not have arrived yet).
    explore_settle_s: float = 3.0
    #: A blocked goal cell: first drive to the nearest passable cell within this radius.
    approach_radius_m: float = 1.0
    frontier_min_cells: int = 3
    return_home: bool = False
    controller: ControllerConfig = field(default_factory=ControllerConfig)


@dataclass(frozen=True, slots=True)
class NavStatus:
    """What the console shows: state, mission, goal, path, progress and the reason."""

    state: State
    mode: Mode
    goal: Goal | None
    waypoints: tuple[Goal, ...]
    waypoint_index: int
    path: tuple[tuple[float, float], ...]
    remaining_m: float
    reason: str | None
    since_ns: int
    goals_reached: int


@dataclass(frozen=True, slots=True)
class NavCommand:
    """The velocity request for this period (zero unless a mission is driving)."""

    linear_mps: float
    angular_radps: float
    driving: bool
