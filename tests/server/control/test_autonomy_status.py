"""The autonomy service's messages built from the navigator's status."""

from __future__ import annotations

from typing import Any

from mapping.planning.nav_types import State
from mapping.planning.navigator import Goal, NavStatus
from server.control.autonomy_status import (
    MAX_PATH_POINTS,
    Owner,
    cancelled,
    is_arm_input,
    start_refusal,
    state_message,
    thin,
)
from server.stream import protocol as p


def status(state: State = "active", remaining_m: float = 3.0, n_path: int = 5) -> NavStatus:
    path = tuple((0.1 * i, 0.0) for i in range(n_path))
    goal = Goal(1.0, 2.0, 0.5)
    return NavStatus(state, "goal", goal, (goal,), 0, path, remaining_m, None, 7, 0)


def msg(st: NavStatus | None, **kw: Any) -> p.AutonomyState:
    args: dict[str, Any] = dict(
        override=None, owner=Owner("c1", "olga"), waypoints=(), leg_total_m=4.0, retreating=False
    )
    args.update(kw)
    return state_message(st, behaviour="stop", ready=True, **args)


def test_idle_without_a_status() -> None:
    m = state_message(
        None,
        override="x",
        owner=None,
        waypoints=(),
        leg_total_m=0.0,
        retreating=True,
        behaviour="retreat",
        ready=False,
    )
    assert (m.state, m.mode, m.owner, m.path, m.reason, m.ready) == ("idle", "none", None, (), None, False)


def test_progress_of_the_leg_and_the_path_while_on() -> None:
    m = msg(status(remaining_m=3.0))
    assert m.state == "active" and m.progress == 0.25 and m.remaining_m == 3.0
    assert len(m.path) == 5 and m.goal.x_m == 1.0 and m.owner == "olga"


def test_an_override_shows_active_as_blocked_with_its_reason() -> None:
    m = msg(status(), override="IR guard: obstacle ahead")
    assert (m.state, m.reason) == ("blocked", "IR guard: obstacle ahead")
    paused = msg(status("paused"), override="tip guard: x")
    assert (paused.state, paused.reason) == ("paused", "tip guard: x")


def test_an_ended_mission_has_no_path_and_ignores_the_override() -> None:
    m = msg(status("succeeded", remaining_m=0.0), override="IR guard: obstacle ahead")
    assert (m.state, m.path, m.progress, m.reason) == ("succeeded", (), 1.0, None)


def test_retreat_mode() -> None:
    assert msg(status(), retreating=True).mode == "retreat"


def test_thin_keeps_the_ends_and_at_most_n_points() -> None:
    path = tuple((float(i), -float(i)) for i in range(1000))
    out = thin(path, MAX_PATH_POINTS)
    assert len(out) == MAX_PATH_POINTS and out[0] == (0.0, -0.0) and out[-1] == (999.0, -999.0)
    assert thin(((0.12345, 1.0),), 5) == ((0.123, 1.0),)


def test_cancelled_keeps_the_mission_and_drops_the_path() -> None:
    c = cancelled(status(), "pre-empted: e-stop", 99)
    assert (c.state, c.reason, c.path, c.remaining_m, c.since_ns, c.mode) == (
        "cancelled",
        "pre-empted: e-stop",
        (),
        0.0,
        99,
        "goal",
    )


def test_arm_input_is_a_move_of_an_arm() -> None:
    assert not is_arm_input(p.Arms())
    assert is_arm_input(p.Arms(front_jog=1)) and is_arm_input(p.Arms(preset="flat"))
    assert is_arm_input(p.Arms(rear_target_rad=0.2))
    assert not is_arm_input(p.Drive(1, True, 0.1, 0.0))


def test_start_refusals_in_order() -> None:
    goal = p.Goal(1.0, 2.0)
    ok = dict(holder=True, enabled=True, ready=True, estop=False, localized=True)
    assert start_refusal(goal, **ok) is None
    assert start_refusal(goal, **{**ok, "holder": False}) == "take the control lease first"
    assert "disabled" in str(start_refusal(goal, **{**ok, "enabled": False}))
    assert "starting up" in str(start_refusal(p.Explore(), **{**ok, "ready": False}))
    assert "e-stop latched" in str(start_refusal(goal, **{**ok, "estop": True}))
    assert "not localized" in str(
        start_refusal(p.Waypoints((p.Waypoint(0.0, 0.0),), True), **{**ok, "localized": False})
    )
    # editing the list is not starting a mission
    assert start_refusal(p.Waypoints((), False), **{**ok, "localized": False, "ready": False}) is None
