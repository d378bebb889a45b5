"""The safety supervisor and the control lease, driven by a fake clock."""

from __future__ import annotations

import math

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from drivers.plc.messages import PlcCommands, decode_commands, encode_commands
from server.control.lease import ControlLease
from server.control.safety import SafetyConfig, SafetyEvent, SafetySupervisor, TrackCommand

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


def make(
    devices: tuple[str, ...] = (), attitude: bool = True, release: bool = True, **cfg: float | bool
) -> tuple[SafetySupervisor, Clock, Events]:
    """A supervisor with the given limits; by default with every device connected, a compass
    that never times out, and the deadman released once (so the first press drives)."""
    cfg.setdefault("attitude_timeout_s", 3600.0)
    clock, events = Clock(), Events()
    sup = SafetySupervisor(SafetyConfig(**cfg), clock, events, required_devices=devices)  # type: ignore[arg-type]
    if attitude:
        sup.on_attitude(0.0, 0.0)
    if release:
        assert sup.drive(True, 0, False, 0.0, 0.0, "op") is None
    return sup, clock, events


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


def test_starts_disarmed_and_never_connected_devices_are_faulted() -> None:
    sup, clock, _ = make(devices=("laser", "plc"), release=False)
    assert sup.drive(True, 1, True, 0.2, 0.0, "op") == "motion blocked: laser fault, plc fault"
    sup.on_device_fault("laser", False)
    sup.on_device_fault("plc", False)
    assert sup.drive(True, 2, True, 0.2, 0.0, "op") == "release the deadman before driving again"
    assert sup.drive(True, 3, False, 0.0, 0.0, "op") is None
    assert sup.drive(True, 4, True, 0.2, 0.0, "op") is None
    clock.advance_ms(20)
    assert sup.tick().left_mps > 0.0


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


def test_held_deadman_stall_needs_a_release_and_a_new_press() -> None:
    sup, clock, events = make(max_linear_accel_mps2=100.0)
    seq = drive_for(sup, clock, 300, 0, 0.4)
    clock.advance_ms(350)  # the link stalls with the deadman still held
    assert sup.tick().left_mps == 0.0
    for _ in range(3):  # the held deadman's next messages: refused, however many
        seq += 1
        assert sup.drive(True, seq, True, 0.4, 0.0, "op") == "release the deadman before driving again"
        clock.advance_ms(50)
        assert sup.tick().left_mps == 0.0
    assert sup.drive(True, seq + 1, False, 0.0, 0.0, "op") is None
    assert sup.drive(True, seq + 2, True, 0.4, 0.0, "op") is None
    clock.advance_ms(20)
    assert sup.tick().left_mps == pytest.approx(0.4)
    assert events.kinds().count("watchdog") == 1


def test_quiet_link_after_a_release_is_no_trip() -> None:
    sup, clock, events = make(max_linear_accel_mps2=100.0)
    seq = drive_for(sup, clock, 200, 0, 0.3)
    assert sup.drive(True, seq + 1, False, 0.0, 0.0, "op") is None
    clock.advance_ms(2000)
    assert not sup.tick().heartbeat
    assert sup.drive(True, seq + 2, True, 0.3, 0.0, "op") is None
    assert "watchdog" not in events.kinds()


def test_speed_is_clamped_and_ramped_both_ways() -> None:
    sup, clock, _ = make(max_linear_mps=0.5, max_linear_accel_mps2=1.0, max_linear_decel_mps2=2.0)
    assert sup.drive(True, 1, True, 99.0, 0.0, "op") is None
    sup.tick()
    clock.advance_ms(100)
    cmd = sup.tick()
    assert cmd.left_mps == pytest.approx(0.02 + 0.1)  # the first step is one 20 ms tick, then 1 m/s^2
    seq = drive_for(sup, clock, 1000, 1, 99.0)
    assert sup.tick().left_mps == pytest.approx(0.5)
    # A lower request with the deadman held slows at the deceleration limit.
    assert sup.drive(True, seq + 1, True, 0.1, 0.0, "op") is None
    clock.advance_ms(100)
    assert sup.tick().left_mps == pytest.approx(0.3)
    clock.advance_ms(100)
    assert sup.tick().left_mps == pytest.approx(0.1)


def test_first_tick_after_a_press_already_moves() -> None:
    sup, _, _ = make()
    sup.tick()
    assert sup.drive(True, 1, True, 0.5, 0.0, "op") is None
    cmd = sup.tick()  # no time has passed since the last tick
    assert cmd.left_mps >= 0.01  # at least 10 mm/s in the register


def test_deadman_release_ramps_unless_configured_off() -> None:
    sup, clock, _ = make(max_linear_accel_mps2=100.0, max_linear_decel_mps2=1.0)
    seq = drive_for(sup, clock, 200, 0, 0.5)
    assert sup.tick().left_mps == pytest.approx(0.5)
    assert sup.drive(True, seq + 1, False, 0.0, 0.0, "op") is None
    clock.advance_ms(100)
    assert sup.tick().left_mps == pytest.approx(0.4)
    sup, clock, _ = make(max_linear_accel_mps2=100.0, max_linear_decel_mps2=1.0, ramp_release=False)
    seq = drive_for(sup, clock, 200, 0, 0.5)
    assert sup.drive(True, seq + 1, False, 0.0, 0.0, "op") is None
    assert sup.tick().left_mps == 0.0


@pytest.mark.parametrize("cause", ["estop", "watchdog", "fault", "operator_lost", "tip", "lease"])
def test_hard_stops_are_immediate(cause: str) -> None:
    sup, clock, _ = make(max_linear_accel_mps2=100.0, max_linear_decel_mps2=0.1)
    drive_for(sup, clock, 300, 0, 0.5)
    assert sup.tick().left_mps == pytest.approx(0.5)
    if cause == "estop":
        sup.estop("op", "test")
    elif cause == "watchdog":
        clock.advance_ms(260)  # 310 ms after the last press
    elif cause == "fault":
        sup.on_device_fault("plc", True)
    elif cause == "operator_lost":
        sup.on_operator_lost("op")
    elif cause == "tip":
        sup.on_attitude(math.radians(30), 0.0)
    else:
        sup.on_lease_change()
    cmd = sup.tick()
    assert (cmd.left_mps, cmd.right_mps) == (0.0, 0.0)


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


def test_a_pause_after_an_estop_reset_is_no_release() -> None:
    sup, clock, _ = make()
    sup.estop("op", "test")
    assert sup.reset_estop("op", "operator") is None
    clock.advance_ms(400)
    assert sup.drive(True, 1, True, 0.2, 0.0, "op") == "release the deadman before driving again"


def test_infrared_guard_refuses_motion_toward_obstacle_only() -> None:
    sup, clock, events = make(
        max_linear_accel_mps2=100.0,
        max_angular_accel_radps2=100.0,
        max_linear_decel_mps2=100.0,
        max_angular_decel_radps2=100.0,
    )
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
    assert sup.set_stair_mode(True, "op") is None
    sup.on_attitude(math.radians(25), 0.0)
    assert "tip_clear" in events.kinds()
    assert sup.drive(True, seq + 2, False, 0.0, 0.0, "op") is None
    assert sup.drive(True, seq + 3, True, 0.3, 0.0, "op") is None
    sup.on_attitude(math.radians(41), 0.0)
    assert sup.tick().left_mps == 0.0


def test_compass_loss_limits_speed_refuses_stair_mode_and_arms() -> None:
    sup, clock, events = make(attitude_timeout_s=0.5, max_linear_accel_mps2=100.0)
    sup.on_arm_angles(0.0, 0.0)
    seq = drive_for(sup, clock, 300, 0, 0.5)
    sup.on_attitude(0.0, 0.0)
    assert sup.tick().left_mps == pytest.approx(0.5)
    assert sup.state.attitude_ok
    clock.advance_ms(510)  # no attitude for longer than the timeout ...
    seq = drive_for(sup, clock, 200, seq, 0.5)
    cmd = sup.tick()
    assert cmd.left_mps == pytest.approx(0.2)  # ... speed limited
    st_ = sup.state
    assert not st_.attitude_ok and st_.max_linear_mps == pytest.approx(0.2)
    assert any("compass lost" in r for r in st_.reasons)
    assert "compass lost" in (sup.set_stair_mode(True, "op") or "")
    assert not sup.state.stair_mode
    assert "compass lost" in (sup.arms(True, None, None, 1, 0, "op") or "")
    assert sup.tick().arms.front_jog == 0
    assert "attitude_lost" in events.kinds()
    sup.on_attitude(0.0, 0.0)  # it comes back
    assert sup.set_stair_mode(True, "op") is None
    assert "attitude_back" in events.kinds()


def test_compass_never_heard_counts_as_lost() -> None:
    sup, _, _ = make(attitude=False, attitude_timeout_s=0.5)
    assert not sup.state.attitude_ok
    assert sup.set_stair_mode(True, "op") is not None


def test_device_fault_stops_tracks_until_recovered_and_rearmed() -> None:
    sup, clock, events = make(max_linear_accel_mps2=100.0)
    seq = drive_for(sup, clock, 200, 0, 0.3)
    sup.on_device_fault("laser", True)
    assert sup.tick().left_mps == 0.0
    assert "laser fault" in sup.state.reasons
    assert sup.drive(True, seq + 1, False, 0.0, 0.0, "op") is None  # released during the fault ...
    sup.on_device_fault("laser", False)
    # ... does not count: the recovery is a trip of its own
    assert sup.drive(True, seq + 2, True, 0.3, 0.0, "op") == "release the deadman before driving again"
    assert events.kinds()[-1] == "device_recovered"


def test_operator_lost_stops_at_once_and_needs_a_release() -> None:
    sup, clock, _ = make(max_linear_accel_mps2=100.0)
    drive_for(sup, clock, 200, 0, 0.3)
    sup.on_operator_lost("op")
    cmd = sup.tick()
    assert cmd.left_mps == 0.0 and not cmd.heartbeat
    # A reconnecting client starts its sequence again, and must release first.
    assert sup.drive(True, 1, True, 0.3, 0.0, "op") == "release the deadman before driving again"
    assert sup.drive(True, 2, False, 0.0, 0.0, "op") is None
    assert sup.drive(True, 3, True, 0.3, 0.0, "op") is None


# ---------------------------------------------------------------- arms


def test_arm_jog_is_hold_to_run_and_a_trip_holds_the_current_angle() -> None:
    sup, clock, _ = make()
    sup.on_arm_angles(math.radians(10), math.radians(-5))
    assert sup.arms(True, None, None, 1, 0, "op") is None
    cmd = sup.tick().arms
    assert (cmd.front_jog, cmd.rear_jog, cmd.moving) == (1, 0, True)
    sup.on_arm_angles(math.radians(12), math.radians(-5))
    clock.advance_ms(310)  # no repeat within the watchdog
    held = sup.tick().arms
    assert (held.front_jog, held.rear_jog, held.moving) == (0, 0, False)
    assert held.front_target_rad == pytest.approx(math.radians(12))
    assert held.rear_target_rad == pytest.approx(math.radians(-5))
    assert "release the deadman" in (sup.arms(True, None, None, 1, 0, "op") or "")
    assert sup.arms(True, None, None, 0, 0, "op") is None  # the jog button's release re-arms
    assert sup.arms(True, None, None, 1, 0, "op") is None


@pytest.mark.parametrize("cause", ["estop", "fault", "operator_lost", "tip", "lease"])
def test_every_trip_stops_the_arms(cause: str) -> None:
    sup, _, _ = make()
    sup.on_arm_angles(0.3, 0.0)
    assert sup.arms(True, None, 0.5, 1, 0, "op") is None
    assert sup.tick().arms.moving
    {
        "estop": lambda: sup.estop("op", "x"),
        "fault": lambda: sup.on_device_fault("plc", True),
        "operator_lost": lambda: sup.on_operator_lost("op"),
        "tip": lambda: sup.on_attitude(0.0, math.radians(40)),
        "lease": sup.on_lease_change,
    }[cause]()
    cmd = sup.tick().arms
    assert (cmd.front_jog, cmd.rear_jog, cmd.moving) == (0, 0, False)
    assert cmd.front_target_rad == pytest.approx(0.3) and cmd.rear_target_rad == pytest.approx(0.0)


def test_arm_motion_refused_during_tip_alarm_and_plc_fault() -> None:
    sup, _, _ = make()
    sup.on_arm_angles(0.3, 0.3)
    sup.on_attitude(math.radians(30), 0.0)
    assert "tip alarm" in (sup.arms(True, None, None, -1, 0, "op") or "")
    assert not sup.tick().arms.moving
    sup.on_attitude(0.0, 0.0)
    sup.on_device_fault("plc FRONT_ARM", True)
    assert sup.drive(True, 1, False, 0.0, 0.0, "op") is None
    assert "plc FRONT_ARM fault" in (sup.arms(True, None, None, 1, 0, "op") or "")
    assert sup.tick().arms.front_jog == 0


def test_past_the_warning_limit_only_moves_toward_flat_are_accepted() -> None:
    sup, _, _ = make(pitch_limit_rad=math.radians(20), tip_warning_margin_rad=math.radians(5))
    sup.on_arm_angles(math.radians(30), math.radians(-20))
    sup.on_attitude(math.radians(16), 0.0)  # past 15 deg: the warning limit
    assert "warning limit" in (sup.arms(True, None, None, 1, 0, "op") or "")  # front up: away from flat
    assert sup.arms(True, None, None, -1, 1, "op") is None  # both toward flat
    assert sup.tick().arms.moving
    assert sup.arms(True, math.radians(10), math.radians(-20), 0, 0, "op") is None
    assert "warning limit" in (sup.arms(True, math.radians(-10), None, 0, 0, "op") or "")  # past flat
    # Under the warning limit every motion is accepted.
    sup.on_attitude(math.radians(5), 0.0)
    assert sup.arms(True, None, None, 1, 0, "op") is None
    # A jog toward flat stops when it reaches flat while tilted.
    sup.on_attitude(math.radians(16), 0.0)
    sup.on_arm_angles(math.radians(2), 0.0)
    assert sup.arms(True, None, None, -1, 0, "op") is None
    sup.on_arm_angles(math.radians(-1), 0.0)
    assert not sup.tick().arms.moving


def test_arm_targets_are_validated_on_the_server() -> None:
    sup, _, _ = make(arm_min_rad=math.radians(-60), arm_max_rad=math.radians(60))
    sup.on_arm_angles(0.0, 0.0)
    assert "outside the arm limits" in (sup.arms(True, math.radians(70), None, 0, 0, "op") or "")
    assert "must be finite" in (sup.arms(True, None, math.nan, 0, 0, "op") or "")
    assert "expected -1, 0 or 1" in (sup.arms(True, None, None, 2, 0, "op") or "")
    assert sup.arms(False, 0.1, None, 0, 0, "viewer") == "not the control lease holder"
    assert sup.arms(True, math.radians(60), None, 0, 0, "op") is None


def test_config_check_names_the_field() -> None:
    with pytest.raises(ValueError, match=r"safety\.watchdog_s"):
        SafetyConfig(watchdog_s=0).check()
    with pytest.raises(ValueError, match=r"safety\.arm_min_rad"):
        SafetyConfig(arm_min_rad=1.0, arm_max_rad=0.5).check()


# ---------------------------------------------------------------- the property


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


WATCHDOG_MS = 300
HOLD = (0.25, -0.25)  # the arm angles the PLC reports throughout


class PlcPath:
    """The PLC command path: the runtime's writes -> holding registers (real codec) -> read back."""

    def __init__(self) -> None:
        from drivers.plc.registers import PlcRegisterMap

        self.map = PlcRegisterMap()
        self.regs: PlcCommands = PlcCommands()

    def write(self, cmd: TrackCommand) -> PlcCommands:
        a = cmd.arms
        sent = PlcCommands(
            left_speed_mps=cmd.left_mps,
            right_speed_mps=cmd.right_mps,
            front_arm_target_rad=a.front_target_rad,
            rear_arm_target_rad=a.rear_target_rad,
            front_arm_jog=a.front_jog,
            rear_arm_jog=a.rear_jog,
            enabled=cmd.enabled,
        )
        self.regs = decode_commands(self.map, encode_commands(self.map, sent))
        return self.regs


class Spec:
    """The issue's invariant, kept from the inputs alone (not from the supervisor).

    Two deadmen, one per channel: ``drive`` (Drive with deadman) and ``arms`` (an Arms
    request with a jog or target; one with neither is its release). A release re-arms only
    when nothing is held. Events are ordered by their index in the sequence (several may
    share a clock time); the watchdog is judged on the clock.
    """

    def __init__(self) -> None:
        self.estop = False
        self.faults: set[str] = set()
        self.tip = False
        self.n = 0
        self.last_trip = 0  # start-up counts as a trip: release first
        self.last_rearm = -1
        self.last_press = {"drive": -1, "arms": -1}
        self.press_ns = {"drive": 0, "arms": 0}
        self.armed_at_press = {"drive": False, "arms": False}
        self.held = {"drive": False, "arms": False}

    def step(self, now: int) -> None:
        self.n += 1
        for chan, held in self.held.items():
            if held and now - self.press_ns[chan] > WATCHDOG_MS * MS_NS:
                self.trip()  # a stall with a deadman held is a trip

    def trip(self) -> None:
        self.last_trip = self.n
        self.held = {"drive": False, "arms": False}

    def press(self, chan: str, now: int) -> None:
        self.last_press[chan], self.press_ns[chan], self.held[chan] = self.n, now, True
        self.armed_at_press[chan] = self.last_trip < self.last_rearm

    def release(self, chan: str) -> None:
        self.held[chan] = False
        if not any(self.held.values()):
            self.last_rearm = self.n

    def motion_allowed(self, chan: str, now: int) -> bool:
        return (
            not self.estop
            and not self.faults
            and self.last_press[chan] > self.last_trip  # pressed after the last trip ...
            and self.armed_at_press[chan]  # ... with a release in between
            and now - self.press_ns[chan] <= WATCHDOG_MS * MS_NS  # within the watchdog
        )


EVENT = st.one_of(
    st.tuples(st.just("drive"), st.booleans(), st.floats(-2, 2), st.floats(-3, 3), st.booleans()),
    st.tuples(st.just("arms"), st.sampled_from([-1, 0, 1]), st.sampled_from([-1, 0, 1]), st.booleans()),
    st.tuples(st.just("gap"), st.sampled_from([0, 1, 20, 50, 150, 290, 310, 350, 700])),
    st.tuples(st.sampled_from(["estop", "reset", "lost", "lease", "tick"])),
    st.tuples(st.just("fault"), st.sampled_from(["laser", "plc", "plc LEFT_MOTOR"]), st.booleans()),
    st.tuples(st.just("attitude"), st.sampled_from([0.0, 0.1, 0.5])),
)


@settings(max_examples=400, deadline=None)
@given(st.lists(EVENT, max_size=50))
@example([("arms", 0, 0, False), ("arms", 1, 0, False), ("gap", 400), ("tick",)])
@example([("estop",), ("drive", False, 0, 0, True), ("drive", True, 0.3, 0, True), ("arms", 1, 0, True)])
@example(
    [("drive", False, 0, 0, True), ("drive", True, 0.3, 0, True), ("gap", 200), ("arms", 0, 0, False)] * 2
)
@example(
    [("drive", False, 0, 0, True), ("drive", True, 0.3, 0, True), ("gap", 350), ("drive", True, 0.3, 0, True)]
)
def test_no_motion_reaches_the_plc_without_a_fresh_armed_deadman(events: list[tuple[object, ...]]) -> None:
    """No non-zero track or arm command reaches the PLC unless the lease holder's deadman was
    pressed after the last trip (and released in between), within the watchdog, with no
    latched e-stop and no fault."""
    clock, log = Clock(), Events()
    # The compass never times out here, so arm presses are not refused for that (it has its test).
    cfg = SafetyConfig(watchdog_s=WATCHDOG_MS / 1000, attitude_timeout_s=3600.0)
    sup = SafetySupervisor(cfg, clock, log, required_devices=())
    sup.on_arm_angles(*HOLD)
    sup.on_attitude(0.0, 0.0)
    plc = PlcPath()
    spec = Spec()
    seq = 0
    for ev in events:
        now = clock.now
        spec.step(now)
        kind = ev[0]
        if kind == "drive":
            _, deadman, lin, ang, holder = ev
            seq += 1
            sup.drive(bool(holder), seq, bool(deadman), float(lin), float(ang), "op")  # type: ignore[arg-type]
            if holder:
                spec.press("drive", now) if deadman else spec.release("drive")
        elif kind == "arms":
            _, fj, rj, target = ev
            front = 0.1 if target else None
            sup.arms(True, front, None, int(fj), int(rj), "op")  # type: ignore[call-overload]
            spec.press("arms", now) if (fj or rj or target) else spec.release("arms")
        elif kind == "gap":
            clock.advance_ms(float(ev[1]))  # type: ignore[arg-type]
        elif kind == "estop":
            sup.estop("op", "test")
            spec.estop = True
            spec.trip()
        elif kind == "reset":
            if spec.estop:
                spec.trip()
            spec.estop = False
            sup.reset_estop("op", "operator")
        elif kind in ("lost", "lease"):
            sup.on_operator_lost("op") if kind == "lost" else sup.on_lease_change()
            spec.trip()
            seq = 0
        elif kind == "fault":
            _, device, on = ev
            if (device in spec.faults) != on:
                spec.trip()
            (spec.faults.add if on else spec.faults.discard)(str(device))
            sup.on_device_fault(str(device), bool(on))
        elif kind == "attitude":
            pitch = float(ev[1])  # type: ignore[arg-type]
            tip = pitch > 0.35  # past the 20 deg limit (0.5 rad), well inside it (0 and 0.1)
            if tip != spec.tip:
                spec.trip()
            spec.tip = tip
            sup.on_attitude(pitch, 0.0)
        spec.step(clock.now)
        regs = plc.write(sup.tick())
        moving_tracks = regs.left_speed_mps != 0.0 or regs.right_speed_mps != 0.0
        moving_arms = regs.front_arm_jog != 0 or regs.rear_arm_jog != 0
        targets = (regs.front_arm_target_rad, regs.rear_arm_target_rad)
        held_targets = all(
            t is None or round(t, 3) == round(h, 3) for t, h in zip(targets, HOLD, strict=True)
        )
        if moving_tracks:
            assert spec.motion_allowed("drive", clock.now), (ev, regs, log.kinds()[-5:])
        if moving_arms or not held_targets:
            assert spec.motion_allowed("arms", clock.now), (ev, regs, log.kinds()[-5:])
        if moving_tracks or moving_arms or not held_targets:
            assert not spec.tip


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
