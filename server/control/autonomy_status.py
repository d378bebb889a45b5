"""The autonomy service's messages: ``AutonomyState`` and ``LinkQuality`` built from the
navigator's status, the conversions between protocol waypoints and navigator goals, and
the rules of who may start a mission when (``start_refusal``) and what counts as teleop
input that pre-empts one.

Pure functions of their arguments (no I/O, no clock); ``server.control.autonomy`` calls
them on the event loop.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from mapping.planning.navigator import Goal, Navigator, NavStatus
from server.control.autonomy_config import LinkBehaviour
from server.control.link import LinkMonitor
from server.stream import protocol as p

#: Most points of the path polyline in ``AutonomyState``.
MAX_PATH_POINTS = 200
#: Navigator states in which a mission is on (driving, blocked or paused).
ON_STATES = ("active", "blocked", "paused")


@dataclass(slots=True)
class Owner:
    """Who started the mission (the lease holder then)."""

    client_id: str
    user: str


def to_goal(w: p.Waypoint | p.Goal) -> Goal:
    return Goal(w.x_m, w.y_m, w.theta_rad)


def to_waypoint(g: Goal) -> p.Waypoint:
    return p.Waypoint(g.x_m, g.y_m, g.theta_rad)


def run_list(goals: list[Goal]) -> Callable[[Navigator], None]:
    """A navigator operation: replace the waypoint list with ``goals`` and run it."""

    def op(nav: Navigator) -> None:
        nav.set_waypoints(goals)
        nav.run_waypoints()

    return op


def thin(path: tuple[tuple[float, float], ...], n: int) -> tuple[tuple[float, float], ...]:
    """At most ``n`` points of ``path`` (evenly spaced, ends kept), rounded to the millimetre."""
    if len(path) <= n:
        return tuple((round(x, 3), round(y, 3)) for x, y in path)
    idx = np.linspace(0, len(path) - 1, n).round().astype(int)
    return tuple((round(path[i][0], 3), round(path[i][1], 3)) for i in idx)


def cancelled(s: NavStatus, reason: str, now_ns: int) -> NavStatus:
    """``s`` as cancelled with ``reason`` (shown before the planner thread confirms it)."""
    return NavStatus(
        "cancelled", s.mode, s.goal, s.waypoints, s.waypoint_index, (), 0.0, reason, now_ns, s.goals_reached
    )


def state_message(
    st: NavStatus | None,
    *,
    override: str | None,
    owner: Owner | None,
    waypoints: tuple[p.Waypoint, ...],
    leg_total_m: float,
    retreating: bool,
    behaviour: LinkBehaviour,
    ready: bool,
) -> p.AutonomyState:
    """The ``AutonomyState`` broadcast: the navigator's status ``st``, with ``override`` (a
    safety reason) shown instead of its own while a mission is on."""
    user = owner.user if owner is not None else None
    if st is None:
        return p.AutonomyState(
            "idle", "none", None, waypoints, 0, (), 0.0, 0.0, None, user, 0, behaviour, ready
        )
    state, reason = st.state, st.reason
    if override is not None and state in ON_STATES:
        state = "blocked" if state == "active" else state
        reason = override
    remaining = st.remaining_m if state in ON_STATES else 0.0
    progress = 1.0 if st.state == "succeeded" else 0.0
    if leg_total_m > 0 and state in ON_STATES:
        progress = max(0.0, min(1.0, 1.0 - remaining / leg_total_m))
    mode = "retreat" if retreating else st.mode
    return p.AutonomyState(
        state,
        mode,
        to_waypoint(st.goal) if st.goal is not None else None,
        waypoints,
        st.waypoint_index,
        thin(st.path, MAX_PATH_POINTS) if state in ON_STATES else (),
        round(remaining, 3),
        round(progress, 3),
        reason,
        user,
        st.goals_reached,
        behaviour,
        ready,
    )


def link_message(link: LinkMonitor) -> p.LinkQuality:
    """The ``LinkQuality`` broadcast of the holder's link."""
    gap = link.gap_s()
    return p.LinkQuality(
        None if link.rtt_s is None else round(link.rtt_s, 4),
        None if gap is None else round(gap, 3),
        link.wifi_dbm,
        link.good(),
    )


def is_arm_input(msg: p.ClientMessage) -> bool:
    """An ``Arms`` message that moves an arm (a press, a preset, a target): teleop input."""
    return isinstance(msg, p.Arms) and bool(
        msg.front_jog
        or msg.rear_jog
        or msg.preset is not None
        or msg.front_target_rad is not None
        or msg.rear_target_rad is not None
    )


def start_refusal(
    msg: p.ClientMessage, holder: bool, enabled: bool, ready: bool, estop: bool, localized: bool
) -> str | None:
    """Why an autonomy message (other than cancel) is refused now, or None: only the lease
    holder, with autonomy enabled; a mission starts only with the planner compiled, the
    e-stop reset and the robot localized."""
    if not holder:
        return "take the control lease first"
    if not enabled:
        return "autonomy is disabled on this server (autonomy.enabled)"
    starting = isinstance(msg, p.Goal | p.Explore) or (isinstance(msg, p.Waypoints) and msg.run)
    if starting and not ready:
        return "autonomy is starting up (compiling the planner); try again in a few seconds"
    if starting and estop:
        return "e-stop latched: reset it before starting autonomy"
    if starting and not localized:
        return "not localized: set the pose (or wait for the search) before starting autonomy"
    return None
