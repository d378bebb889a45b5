"""``server/control/telemetry.py``: the PLC's raw values as the console and the infrared
guard see them, and the ``Telemetry`` message built from them."""

from __future__ import annotations

import json
import math

import pytest

from drivers.plc.infrared import AdcConfig, distance_to_volts
from drivers.plc.messages import PlcFault
from server.control.safety_types import SafetyState, TrackCommand
from server.control.telemetry import LatestTelemetry, fault_names, infrared_ring, telemetry_message
from server.stream import protocol as p

ADC = AdcConfig()


def counts(distance_m: float) -> int:
    return ADC.volts_to_counts(distance_to_volts(distance_m))


def test_fault_names_follow_the_bits() -> None:
    assert fault_names(0) == ()
    assert fault_names(int(PlcFault.LEFT_MOTOR | PlcFault.INFRARED)) == ("LEFT_MOTOR", "INFRARED")
    assert fault_names(0xFFFF) == tuple(f.name for f in PlcFault)  # unknown high bits are ignored


def test_infrared_ring_in_range_near_far_and_missing() -> None:
    bearings = (0.0, 0.5, 1.0, 1.5, 2.0)
    raw = (counts(0.5), counts(0.17), counts(3.0), 5000)  # the fifth sensor sent nothing
    shown, distances = infrared_ring(raw, bearings, ADC)
    assert [s.bearing_rad for s in shown] == list(bearings)
    assert [s.status for s in shown] == ["in_range", "too_near", "too_far", "unknown", "unknown"]
    assert shown[0].distance_m == pytest.approx(0.5, abs=0.01)
    assert shown[1].distance_m is None and shown[2].distance_m is None
    # The guard sees "too near" as an obstacle at 0 m, and nothing where out of range or unknown.
    assert distances[0] == pytest.approx(0.5, abs=0.01)
    assert distances[1:] == [0.0, None, None, None]


def test_infrared_ring_with_fewer_bearings_ignores_extra_sensors() -> None:
    shown, distances = infrared_ring((counts(1.0), counts(1.0), counts(1.0)), (0.0,), ADC)
    assert len(shown) == len(distances) == 1
    assert distances[0] == pytest.approx(1.0, abs=0.02)


def test_latest_telemetry_starts_unknown() -> None:
    lat = LatestTelemetry()
    assert math.isnan(lat.left_mps) and math.isnan(lat.pitch_rad)
    assert lat.ir == () and lat.gps is None and lat.camera == 1


def test_telemetry_message_combines_latest_values_command_and_safety() -> None:
    ir = (p.IrDistance(0.0, 0.8, "in_range"),)
    lat = LatestTelemetry(
        left_mps=0.11,
        right_mps=0.12,
        front_arm_rad=0.2,
        rear_arm_rad=-0.1,
        ir=ir,
        pitch_rad=0.05,
        roll_rad=-0.02,
        camera=2,
        plc_faults=("REAR_ARM",),
    )
    cmd = TrackCommand(0.3, 0.25, True, False)
    st = SafetyState(
        estop=False,
        estop_reason=None,
        reasons=(),
        stair_mode=True,
        armed=True,
        linear_mps=0.0,
        angular_radps=0.0,
        pitch_limit_rad=0.7,
        roll_limit_rad=0.4,
        max_linear_mps=0.5,
        max_angular_radps=1.0,
    )
    msg = telemetry_message(123, lat, cmd, st)
    assert (msg.stamp_ns, msg.left_cmd_mps, msg.right_cmd_mps) == (123, 0.3, 0.25)
    assert (msg.left_mps, msg.right_mps, msg.front_arm_rad, msg.rear_arm_rad) == (0.11, 0.12, 0.2, -0.1)
    assert msg.ir == ir and (msg.pitch_rad, msg.roll_rad) == (0.05, -0.02)
    assert (msg.pitch_limit_rad, msg.roll_limit_rad, msg.stair_mode) == (0.7, 0.4, True)
    assert (msg.tracks_enabled, msg.heartbeat) == (cmd.enabled, cmd.heartbeat)
    assert msg.camera == 2 and msg.plc_faults == ("REAR_ARM",) and msg.gps is None
    wire = json.loads(p.encode_json(msg))
    assert wire["type"] == "Telemetry" and wire["plc_faults"] == ["REAR_ARM"]
    assert (wire["tracks_enabled"], wire["heartbeat"]) == (False, True)
