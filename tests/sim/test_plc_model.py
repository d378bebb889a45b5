"""SimPlcModel: PLC commands reach the simulated robot; telemetry fits the register map."""

from __future__ import annotations

import math

from drivers.plc.infrared import AdcConfig, counts_to_reading
from drivers.plc.messages import PlcCommands, PlcStatus, decode_telemetry, encode_telemetry
from drivers.plc.registers import PlcRegisterMap
from mapping.types import Pose2D
from sim.plc_model import SimPlcModel
from sim.simulation import SimConfig, Simulation


def _model() -> tuple[Simulation, SimPlcModel]:
    sim = Simulation(SimConfig(seed=1))
    rmap = PlcRegisterMap()
    return sim, SimPlcModel(sim, rmap.adc, rmap.ir_count, lambda: sim.now_ns)


def _run(sim: Simulation, seconds: float) -> None:
    for _ in range(round(seconds * sim.config.step_hz)):
        sim.step()


def test_track_setpoints_drive_the_robot_and_come_back_as_telemetry() -> None:
    sim, model = _model()
    model.step(PlcCommands(left_speed_mps=0.3, right_speed_mps=0.3, enabled=True), 0.02)
    _run(sim, 2.0)
    t = model.step(model.last_commands, 0.02)
    assert t.left_speed_mps == 0.3 and t.right_speed_mps == 0.3
    assert sim.true_pose().x_m > sim.world.start_pose.x_m + 0.4
    assert t.status & PlcStatus.TRACKS_MOVING
    assert (t.left_count, t.right_count) == tuple(c % 2**32 for c in sim.encoder_counts())
    rmap = PlcRegisterMap()
    back = decode_telemetry(rmap, encode_telemetry(rmap, t), t.host_stamp_ns, None)
    assert (back.left_count, back.right_count, back.ir_counts) == (t.left_count, t.right_count, t.ir_counts)


def test_arm_targets_jog_and_hold() -> None:
    sim, model = _model()
    model.step(
        PlcCommands(front_arm_target_rad=math.radians(20), rear_arm_target_rad=math.radians(-10)), 0.02
    )
    _run(sim, 2.0)
    t = model.step(model.last_commands, 0.0)
    assert math.isclose(t.front_arm_rad, math.radians(20), abs_tol=1e-9)
    assert math.isclose(t.rear_arm_rad, math.radians(-10), abs_tol=1e-9)
    assert t.status & PlcStatus.ARMS_AT_TARGET
    model.step(PlcCommands(front_arm_jog=1, rear_arm_jog=-1), 0.02)
    _run(sim, 1.0)
    jogged = model.step(PlcCommands(), 0.0)  # jog released: hold here
    assert jogged.front_arm_rad > math.radians(45) and jogged.rear_arm_rad < math.radians(-35)
    _run(sim, 1.0)
    held = model.step(PlcCommands(), 0.0)
    assert math.isclose(held.front_arm_rad, jogged.front_arm_rad, abs_tol=1e-9)


def test_infrared_counts_read_back_as_the_true_distances() -> None:
    sim, model = _model()
    sim.robot.pose = Pose2D(2.0, 1.5, 0.0)  # right side 0.25 m from the body to the wall at y = 1.0
    t = model.step(PlcCommands(), 0.0)
    adc = AdcConfig()
    right = counts_to_reading(t.ir_counts[4], adc)  # sensor 4 looks right (-90 degrees)
    assert right.status == "in_range" and right.distance_m is not None
    assert abs(right.distance_m - 0.25) < 0.03
    front = counts_to_reading(t.ir_counts[1], adc)  # nothing within 1.5 m ahead
    assert front.status == "too_far"
    assert t.gps is not None and t.status & PlcStatus.GPS_FIX
