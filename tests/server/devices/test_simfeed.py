"""The direct sim feed's PLC: the same PLC logic and machine model as the bus emulator."""

from __future__ import annotations

import math

from drivers.compass.types import CompassMsg
from drivers.plc.messages import PlcTelemetry
from mapping.config import RobotConfig
from mapping.mapper import Mapper
from server.control.runtime import RobotRuntime
from server.control.safety import SafetyConfig
from server.devices.simfeed import InProcessSim, SimPlc
from server.settings import InfraredSettings
from server.stream.hub import Hub
from server.stream.mapstream import MapStream
from sim.simulation import SimConfig, Simulation


def _plc() -> tuple[Simulation, SimPlc]:
    sim = Simulation(SimConfig(seed=1))
    plc = SimPlc(sim, lambda: sim.now_ns)
    plc.set_enabled(True)
    plc.set_heartbeat(True)
    plc.step()
    plc.step()  # a live heartbeat at rest re-arms the PLC's watchdog
    assert not plc.logic.watchdog_tripped
    return sim, plc


def _run(simulation: Simulation, seconds: float, plc: SimPlc) -> None:
    for _ in range(round(seconds * simulation.config.step_hz)):
        plc.step()
        simulation.step()


def test_a_jog_moves_the_arm_while_it_lasts_not_one_step() -> None:
    sim, plc = _plc()
    plc.set_arms(None, None, front_jog=1)
    _run(sim, 1.0, plc)
    rate = sim.config.arms.rate_rad_s
    assert sim.robot.front_arm_rad > 0.9 * rate  # about one second of travel, far beyond 5 deg
    assert sim.robot.front_arm_rad > math.radians(10)
    plc.set_arms(None, None)  # jog released: the arm holds
    held = sim.robot.front_arm_rad
    _run(sim, 0.5, plc)
    assert abs(sim.robot.front_arm_rad - held) < math.radians(1)


def test_heartbeat_loss_stops_a_jog_and_the_tracks() -> None:
    sim, plc = _plc()
    plc.set_tracks(0.3, 0.3)
    plc.set_arms(None, None, front_jog=1)
    _run(sim, 0.5, plc)
    assert sim.robot.left_speed_mps > 0.2
    plc.set_heartbeat(False)  # the runtime stopped the heartbeat (or died)
    _run(sim, 1.5, plc)
    assert plc.logic.watchdog_tripped
    assert sim.robot.left_speed_mps == 0.0
    angle = sim.robot.front_arm_rad
    _run(sim, 0.5, plc)
    assert sim.robot.front_arm_rad == angle


def test_telemetry_is_the_plc_telemetry_type() -> None:
    _, plc = _plc()
    assert isinstance(plc.telemetry(), PlcTelemetry)


class Clock:
    def __init__(self) -> None:
        self.now_ns = 10**9

    def __call__(self) -> int:
        return self.now_ns


def test_writes_are_counted_and_kept_in_order() -> None:
    clock = Clock()
    plc = SimPlc(Simulation(SimConfig(seed=0)), clock)
    for i in range(3):
        clock.now_ns += 1000
        plc.set_tracks(0.1 * i, -0.1 * i)
    assert plc.writes == 3
    assert list(plc.history) == [(10**9 + 1000 * (i + 1), 0.1 * i, -0.1 * i) for i in range(3)]


def test_the_feed_speaks_the_drivers_message_types() -> None:
    clock = Clock()
    mapper = Mapper(RobotConfig())
    runtime = RobotRuntime(
        mapper, Hub(MapStream(lambda: mapper.grid)), SafetyConfig(), InfraredSettings(), clock=clock
    )
    feed = InProcessSim(runtime, SimConfig(seed=0), clock=clock)
    feed.plc.set_camera(3)
    telemetry = feed.plc.telemetry()
    assert type(telemetry) is PlcTelemetry  # the PLC's own type, not a look-alike
    assert telemetry.camera == 3 and len(telemetry.ir_counts) == 8
    assert telemetry.faults == 0
    runtime.on_telemetry(telemetry)
    runtime.on_compass(CompassMsg(clock(), 0.1, 0.02, -0.01))
    assert runtime.callback_errors == 0
    msg = runtime.telemetry_message()
    assert msg.camera == 3 and msg.pitch_rad == 0.02 and len(msg.ir) == 8
