"""``server/control/safety_guards.py``: the sensor guards as the supervisor applies them
(infrared sectors, tip alarm with hysteresis, compass loss, device faults)."""

from __future__ import annotations

import math

import pytest

from server.control.safety import SafetyConfig, SafetySupervisor
from tests.server.control.test_safety import drive_for, make


def test_infrared_sectors_flag_only_the_side_the_obstacle_is_on() -> None:
    sup, clock, events = make()
    sup.on_ir((None, 0.1), (0.0, math.pi))  # behind, inside the stop distance
    assert "infrared: obstacle behind" in sup.state.reasons
    assert "infrared: obstacle ahead" not in sup.state.reasons
    drive_for(sup, clock, 300, 0, 0.3)
    assert sup.tick().left_mps > 0  # forward, away from it, is allowed
    sup.on_ir((0.0, None), (2 * math.pi, math.pi))  # "too near" straight ahead (bearing wraps)
    assert sup.tick().left_mps == 0.0
    assert [k for k in events.kinds() if k.startswith("ir_")] == ["ir_rear", "ir_front", "ir_rear_clear"]
    with pytest.raises(ValueError, match="one bearing per distance"):
        sup.on_ir((None,), (0.0, 1.0))


def test_tip_alarm_clears_only_inside_the_hysteresis_and_stair_mode_needs_the_compass() -> None:
    sup, clock, events = make()
    limit = sup.config.pitch_limit_rad
    hyst = sup.config.tip_hysteresis_rad
    sup.on_attitude(limit + 0.01, 0.0)
    assert "tip alarm" in sup.state.reasons
    sup.on_attitude(limit - hyst / 2, 0.0)  # below the limit, not yet past the hysteresis
    assert "tip alarm" in sup.state.reasons
    sup.on_attitude(limit - 2 * hyst, 0.0)
    assert "tip alarm" not in sup.state.reasons
    assert events.kinds().count("tip_alarm") == 1 and events.kinds().count("tip_clear") == 1
    sup.on_attitude(math.nan, 0.0)  # a reading that is no number is a tip, never a pass
    assert "tip alarm" in sup.state.reasons
    lost = SafetySupervisor(SafetyConfig(attitude_timeout_s=1.0), clock, None, required_devices=())
    assert lost.set_stair_mode(True, "op") == "stair mode refused: attitude unknown (compass lost)"


def test_a_device_fault_and_its_recovery_each_trip_once() -> None:
    sup, _clock, events = make(devices=("laser",))
    assert "laser fault" in sup.state.reasons
    sup.on_device_fault("laser", False)
    sup.on_device_fault("laser", False)  # no change: no second event
    assert "laser fault" not in sup.state.reasons
    sup.on_device_fault("laser", True)
    assert events.kinds().count("device_recovered") == 1 and events.kinds().count("device_fault") == 1
    assert not sup.state.armed  # a fault is a trip: release before driving again
