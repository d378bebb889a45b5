"""Settings of supervised autonomy: the ``[autonomy]`` table (defaults in ``docs/autonomy.md``).

The costmap and navigator sections are ``mapping.planning``'s own configurations
(``[autonomy.costmap]``, ``[autonomy.navigator]``, ``[autonomy.navigator.controller]``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from mapping.planning.costmap import CostmapConfig
from mapping.planning.nav_types import NavigatorConfig

LinkBehaviour = Literal["stop", "retreat"]


@dataclass(frozen=True)
class AutonomyConfig:
    """How the server runs the navigator and what it does when the operator's link drops.

    Attributes:
        enabled: accept ``Goal``/``Waypoints``/``Explore`` at all.
        control_hz: navigator updates (and drive requests to the supervisor) per second; must
            stay above ``1 / safety.watchdog_s`` so the supervisor's watchdog stays fed.
        costmap_period_s: how often a fresh copy of the grid is handed to the planner.
        status_hz: ``AutonomyState`` broadcasts per second while a mission is on.
        link_behaviour: ``stop`` (hard stop, mission cancelled) or ``retreat`` (drive back
            along the recorded trail to the last point with a good link, then stop and wait).
        link_timeout_s: the lease holder's link counts as lost after this long without any
            message from it (the console sends one at 15 Hz while it holds the lease).
        ping_hz: ``Ping`` probes to the lease holder per second (round-trip time).
        good_rtt_s: a round trip above this makes the link "poor" on the trail.
        trail_spacing_m: trail points are recorded this far apart.
        trail_max_points: the trail keeps at most this many points (oldest dropped).
        wireless_path: where the Wi-Fi signal level is read (absent: no signal figure).
    """

    enabled: bool = True
    control_hz: float = 10.0
    costmap_period_s: float = 0.5
    status_hz: float = 2.0
    link_behaviour: LinkBehaviour = "stop"
    link_timeout_s: float = 0.25
    ping_hz: float = 2.0
    good_rtt_s: float = 0.3
    trail_spacing_m: float = 0.25
    trail_max_points: int = 4000
    wireless_path: str = "/proc/net/wireless"
    costmap: CostmapConfig = field(default_factory=CostmapConfig)
    navigator: NavigatorConfig = field(default_factory=NavigatorConfig)

    def check(self, watchdog_s: float) -> None:
        """Raise ``ValueError`` naming the key when a value cannot work."""
        for key in ("control_hz", "costmap_period_s", "status_hz", "link_timeout_s", "ping_hz", "good_rtt_s"):
            value = getattr(self, key)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"autonomy.{key}: must be a positive number, got {value}")
        if 1.0 / self.control_hz >= watchdog_s:
            raise ValueError(
                f"autonomy.control_hz: {self.control_hz} Hz would starve the safety watchdog "
                f"({watchdog_s} s); use more than {1.0 / watchdog_s:.1f} Hz"
            )
        if self.trail_spacing_m <= 0 or self.trail_max_points < 2:
            raise ValueError("autonomy.trail_spacing_m must be > 0 and trail_max_points >= 2")
