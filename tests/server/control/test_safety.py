"""The safety supervisor and the control lease, driven by a fake clock."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from server.control.lease import ControlLease
from server.control.safety import SafetyConfig, SafetyEvent, SafetySupervisor

MS_NS = 1_000_000


class Clock:
    def __init__(self) -> None:
        self.now = 1_000 * MS_NS

    def __call__(self) -> int:
        return self.now

    def advance_ms(self, ms: float) -> None:
        self.now += int(ms * MS_NS)


class Events:
    def __init__(self) -> None:
        self.events: list[SafetyEvent] = []

    def on_safety_event(self, event: SafetyEvent) -> None:
        self.events.append(event)

    def kinds(self) -> list[str]:
        return [e.kind for e in self.events]


def make(**cfg: float) -> tuple[SafetySupervisor, Clock, Events]:
    clock, events = Clock(), Events()
    return SafetySupervisor(SafetyConfig(**cfg), clock, events), clock, events


def drive_for(sup: SafetySupervisor, clock: Clock, ms: int, seq0: int, lin: float, ang: float = 0.0) -> int:
    seq = seq0
    for _ in range(ms // 50):
        seq += 1
        assert sup.drive(True, seq, True, lin, ang, "op") is None
        sup.tick()
        clock.advance_ms(50)
    return seq


def test_deadman_off_means_zero() -> None:
    sup, clock, _ = make(max_linear_accel_mps2=100.0)
    assert sup.drive(True, 1, False, 0.4, 0.0, "op") is None
    clock.advance_ms(20)
    cmd = sup.tick()
    assert (cmd.left_mps, cmd.right_mps) == (0.0, 0.0)
    assert cmd.heartbeat


def test_only_holder_drives_and_sequence_must_increase() -> None:
    sup, _, _ = make()
    assert sup.drive(False, 1, True, 0.2, 0.0, "viewer") == "not the control lease holder"
    assert sup.drive(True, 5, True, 0.2, 0.0, "op") is None
    assert "stale sequence" in (sup.drive(True, 5, True, 0.2, 0.0, "op") or "")
    assert "stale sequence" in (sup.drive(True, 4, True, 0.2, 0.0, "op") or "")


def test_watchdog_zeroes_tracks_and_stops_heartbeat() -> None:
    sup, clock, events = make(max_linear_accel_mps2=100.0)
    drive_for(sup, clock, 500, 0, 0.4)
    assert sup.tick().left_mps == pytest.approx(0.4)
    clock.advance_ms(250)
    cmd = sup.tick()
    assert cmd.left_mps == pytest.approx(0.4) and cmd.heartbeat
    clock.advance_ms(60)  # 310 ms after the last command
    cmd = sup.tick()
    assert (cmd.left_mps, cmd.right_mps, cmd.heartbeat) == (0.0, 0.0, False)
    assert "watchdog" in events.kinds()


def test_speed_is_clamped_and_acceleration_limited() -> None:
    sup, clock, _ = make(max_linear_mps=0.5, max_linear_accel_mps2=1.0)
    assert sup.drive(True, 1, True, 99.0, 0.0, "op") is None
    sup.tick()
    clock.advance_ms(100)
    cmd = sup.tick()
    assert cmd.left_mps == pytest.approx(0.1)  # 1 m/s^2 for 0.1 s
    seq = drive_for(sup, clock, 1000, 1, 99.0)
    assert sup.tick().left_mps == pytest.approx(0.5)
    # Slowing down is immediate.
    assert sup.drive(True, seq + 1, True, 0.1, 0.0, "op") is None
    assert sup.tick().left_mps == pytest.approx(0.1)


def test_nan_and_inf_requests_are_zero() -> None:
    sup, clock, _ = make(max_linear_accel_mps2=100.0)
    assert sup.drive(True, 1, True, math.nan, math.inf, "op") is None
    clock.advance_ms(50)
    cmd = sup.tick()
    assert math.isfinite(cmd.left_mps) and math.isfinite(cmd.right_mps)


def test_turning_maps_to_opposite_track_speeds() -> None:
    sup, clock, _ = make(max_angular_accel_radps2=100.0, tread_m=0.5)
    sup.tick()
    assert sup.drive(True, 1, True, 0.0, 1.0, "op") is None
    clock.advance_ms(50)
    cmd = sup.tick()
    assert cmd.left_mps == pytest.approx(-0.25) and cmd.right_mps == pytest.approx(0.25)


def test_estop_latches_and_reset_never_restarts_motion() -> None:
    sup, clock, events = make(max_linear_accel_mps2=100.0)
    seq = drive_for(sup, clock, 300, 0, 0.3)
    sup.estop(None, "button")
    cmd = sup.tick()
    assert (cmd.left_mps, cmd.enabled) == (0.0, False)
    assert sup.drive(True, seq + 1, True, 0.3, 0.0, "op") == "e-stop latched"
    assert sup.reset_estop("viewer", "viewer") == "only an operator may reset the e-stop"
    assert sup.state.estop
    assert sup.reset_estop("op", "operator") is None
    assert not sup.state.estop
    # The operator is still holding the deadman: no restart until it is released.
    clock.advance_ms(50)
    assert sup.drive(True, seq + 2, True, 0.3, 0.0, "op") == "release the deadman before driving again"
    assert sup.tick().left_mps == 0.0
    assert sup.drive(True, seq + 3, False, 0.0, 0.0, "op") is None
    assert sup.drive(True, seq + 4, True, 0.3, 0.0, "op") is None
    clock.advance_ms(50)
    assert sup.tick().left_mps == pytest.approx(0.3)
    assert events.kinds().count("estop") == 1 and "estop_reset" in events.kinds()


def test_estop_rearms_after_a_pause_longer_than_the_watchdog() -> None:
    sup, clock, _ = make()
    sup.estop("op", "test")
    assert sup.reset_estop("op", "operator") is None
    clock.advance_ms(400)
    assert sup.drive(True, 1, True, 0.2, 0.0, "op") is None


def test_infrared_guard_refuses_motion_toward_obstacle_only() -> None:
    sup, clock, events = make(max_linear_accel_mps2=100.0, max_angular_accel_radps2=100.0)
    sup.on_ir([0.2, None], [0.0, math.pi])
    assert sup.drive(True, 1, True, 0.3, 0.0, "op") is None
    clock.advance_ms(50)
    assert sup.tick().left_mps == 0.0
    assert sup.drive(True, 2, True, -0.3, 0.0, "op") is None
    clock.advance_ms(50)
    assert sup.tick().left_mps == pytest.approx(-0.3)
    assert sup.drive(True, 3, True, 0.0, 0.5, "op") is None
    clock.advance_ms(50)
    assert sup.tick().right_mps > 0.0
    assert "ir_front" in events.kinds()
    # Obstacle appearing while driving forward stops the forward motion at once.
    sup.on_ir([None, None], [0.0, math.pi])
    seq = drive_for(sup, clock, 200, 3, 0.3)
    sup.on_ir([0.1, None], [0.1, math.pi])
    assert sup.tick().left_mps == 0.0
    assert sup.drive(True, seq + 1, True, 0.3, 0.0, "op") is None
    assert sup.tick().left_mps == 0.0


def test_tip_guard_stops_alarms_and_stair_mode_raises_limit() -> None:
    sup, clock, events = make(pitch_limit_rad=math.radians(20), stair_pitch_limit_rad=math.radians(40))
    seq = drive_for(sup, clock, 200, 0, 0.3)
    sup.on_attitude(math.radians(25), 0.0)
    assert sup.tick().left_mps == 0.0
    assert "tip_alarm" in events.kinds()
    assert "motion blocked" in (sup.drive(True, seq + 1, True, 0.3, 0.0, "op") or "")
    sup.set_stair_mode(True, "op")
    sup.on_attitude(math.radians(25), 0.0)
    assert "tip_clear" in events.kinds()
    assert sup.drive(True, seq + 2, False, 0.0, 0.0, "op") is None
    assert sup.drive(True, seq + 3, True, 0.3, 0.0, "op") is None
    sup.on_attitude(math.radians(41), 0.0)
    assert sup.tick().left_mps == 0.0


def test_device_fault_stops_tracks_until_recovered_and_rearmed() -> None:
    sup, clock, events = make(max_linear_accel_mps2=100.0)
    seq = drive_for(sup, clock, 200, 0, 0.3)
    sup.on_device_fault("laser", True)
    assert sup.tick().left_mps == 0.0
    assert "laser fault" in sup.state.reasons
    sup.on_device_fault("laser", False)
    assert sup.drive(True, seq + 1, True, 0.3, 0.0, "op") == "release the deadman before driving again"
    assert events.kinds()[-1] == "device_recovered"


def test_operator_lost_stops_at_once() -> None:
    sup, clock, _ = make(max_linear_accel_mps2=100.0)
    drive_for(sup, clock, 200, 0, 0.3)
    sup.on_operator_lost("op")
    cmd = sup.tick()
    assert cmd.left_mps == 0.0 and not cmd.heartbeat
    # A reconnecting client starts its sequence again.
    assert sup.drive(True, 1, True, 0.3, 0.0, "op") is None


@given(
    st.lists(
        st.tuples(
            st.integers(0, 400),
            st.booleans(),
            st.floats(allow_nan=True, allow_infinity=True),
            st.floats(allow_nan=True, allow_infinity=True),
        ),
        max_size=60,
    )
)
def test_output_never_exceeds_limits(requests: list[tuple[int, bool, float, float]]) -> None:
    sup, clock, _ = make(max_linear_mps=0.5, max_angular_radps=1.0, tread_m=0.4)
    bound = 0.5 + 1.0 * 0.2 + 1e-9
    for seq, (gap_ms, deadman, lin, ang) in enumerate(requests, start=1):
        clock.advance_ms(gap_ms)
        sup.drive(True, seq, deadman, lin, ang, "op")
        cmd = sup.tick()
        assert abs(cmd.left_mps) <= bound and abs(cmd.right_mps) <= bound
        clock.advance_ms(301)
        stopped = sup.tick()
        assert (stopped.left_mps, stopped.right_mps, stopped.heartbeat) == (0.0, 0.0, False)


def test_config_check_names_the_field() -> None:
    with pytest.raises(ValueError, match=r"safety\.watchdog_s"):
        SafetyConfig(watchdog_s=0).check()


def test_lease_take_over_release_and_drop() -> None:
    clock, events = Clock(), Events()
    lease = ControlLease(clock, events)
    assert lease.take("c1", "viewer1", "viewer") == "viewers cannot take control"
    assert lease.holder is None
    assert lease.take("c1", "alice", "operator") is None
    assert lease.holds("c1") and lease.holder_user == "alice"
    assert lease.take("c2", "bob", "operator") is None
    assert lease.holds("c2") and not lease.holds("c1")
    assert "took over control from alice" in events.events[-1].message
    assert not lease.drop_client("c1")
    assert lease.drop_client("c2")
    assert lease.holder is None
    lease.take("c3", "alice", "operator")
    lease.release("c3")
    assert lease.holder is None
    assert [e.kind for e in events.events] == ["lease"] * 5
