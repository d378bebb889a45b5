"""``server/devices/simfeed.py``: the in-process simulated robot. Its PLC keeps the real
PLC's watchdog, and it feeds the runtime the drivers' own message types."""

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


class Clock:
    def __init__(self) -> None:
        self.now_ns = 10**9

    def __call__(self) -> int:
        return self.now_ns


def moving(sim: Simulation, clock: Clock, plc: SimPlc, seconds: float = 0.5) -> float:
    """Apply the PLC's commands, step the physics ``seconds``; return the left track speed."""
    plc._command()
    clock.now_ns += round(seconds * 1e9)
    sim.advance_to(sim.now_ns + round(seconds * 1e9))
    return sim.robot.left_speed_mps


def test_tracks_move_only_with_a_live_heartbeat_and_enabled() -> None:
    clock = Clock()
    sim = Simulation(SimConfig(seed=0))
    plc = SimPlc(sim, clock, watchdog_s=0.5)
    plc.set_tracks(0.2, 0.2)
    assert moving(sim, clock, plc) == 0.0  # no heartbeat yet: the PLC's watchdog holds
    plc.set_heartbeat(True)
    assert moving(sim, clock, plc) > 0.1
    plc.set_enabled(False)
    assert moving(sim, clock, plc, 2.0) == 0.0  # disabled (e-stop): the tracks stop


def test_a_stale_heartbeat_stops_the_tracks() -> None:
    clock = Clock()
    sim = Simulation(SimConfig(seed=0))
    plc = SimPlc(sim, clock, watchdog_s=0.5)
    plc.set_heartbeat(True)
    plc.set_tracks(0.2, 0.2)
    assert moving(sim, clock, plc, 0.4) > 0.0
    clock.now_ns += 10**9  # the heartbeat stops advancing for longer than the watchdog
    assert moving(sim, clock, plc, 2.0) == 0.0


def test_writes_are_counted_and_kept_in_order() -> None:
    clock = Clock()
    plc = SimPlc(Simulation(SimConfig(seed=0)), clock)
    for i in range(3):
        clock.now_ns += 1000
        plc.set_tracks(0.1 * i, -0.1 * i)
    assert plc.writes == 3
    assert list(plc.history) == [(10**9 + 1000 * (i + 1), 0.1 * i, -0.1 * i) for i in range(3)]


def test_arm_targets_and_jogs_reach_the_simulated_arms() -> None:
    plc = SimPlc(Simulation(SimConfig(seed=0)), Clock())
    plc.set_arms(0.3, None)
    plc.set_arms(None, None, front_jog=1, rear_jog=-1)
    assert plc.arm_targets == [0.3 + math.radians(5.0), -math.radians(5.0)]
    plc.set_camera(2)
    assert plc.camera == 2


def test_the_feed_speaks_the_drivers_message_types() -> None:
    clock = Clock()
    mapper = Mapper(RobotConfig())
    runtime = RobotRuntime(
        mapper, Hub(MapStream(lambda: mapper.grid)), SafetyConfig(), InfraredSettings(), clock=clock
    )
    feed = InProcessSim(runtime, SimConfig(seed=0), clock=clock)
    feed.plc.set_camera(3)
    telemetry = feed._telemetry(clock())
    assert type(telemetry) is PlcTelemetry  # the PLC's own type, not a look-alike
    assert telemetry.camera == 3 and len(telemetry.ir_counts) == 8
    assert (telemetry.status, telemetry.faults, telemetry.gps) == (0, 0, None)
    runtime.on_telemetry(telemetry)
    runtime.on_compass(CompassMsg(clock(), 0.1, 0.02, -0.01))
    assert runtime.callback_errors == 0
    msg = runtime.telemetry_message()
    assert msg.camera == 3 and msg.pitch_rad == 0.02 and len(msg.ir) == 8
