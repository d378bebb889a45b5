"""The runtime's safety wiring end to end, observed at the PLC emulator's holding registers:
websocket client -> server -> supervisor -> the real PLC driver over a pty -> the emulator
(``serve --sim``, the pty feed); and driver callbacks never raising into the drivers."""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import math
import threading
import time
from collections.abc import AsyncIterator, Callable

import numpy as np

from drivers.plc.emulator import PlcEmulator
from drivers.plc.messages import PlcCommands, PlcFault, PlcStatus
from mapping.config import RobotConfig
from mapping.mapper import Mapper
from mapping.types import Pose2D
from server.control.runtime import RobotRuntime
from server.control.safety import SafetyConfig, TrackCommand
from server.devices.simfeed import SimPlc
from server.maps.frame import MapFrame
from server.settings import InfraredSettings
from server.stream.hub import Hub
from server.stream.mapstream import MapStream
from sim.plc_model import SimPlcModel
from sim.simulation import SimConfig, Simulation
from sim.world import Ramp
from tests.server.control.test_teleop import PLC_POLL_S, drive, drive_for, holder, release_when_ready
from tests.server.harness import Running, WsClient
from tests.util import MS

WATCHDOG_S = 0.3  # the settings default


def emulator(server: Running) -> PlcEmulator:
    assert server.runtime.sim is not None and server.runtime.sim.plc_emulator is not None
    return server.runtime.sim.plc_emulator


async def registers_until(
    server: Running, pred: Callable[[PlcCommands], bool], timeout_ms: float, what: str
) -> tuple[int, PlcCommands]:
    """Read the emulator's holding registers every millisecond until ``pred``; returns the
    monotonic time it first held and the registers."""
    emu = emulator(server)
    deadline = time.monotonic() + timeout_ms * MS
    while True:
        regs = await emu.read_holding_commands()
        if pred(regs):
            return time.monotonic_ns(), regs
        assert time.monotonic() < deadline, f"timed out waiting for {what}; registers {regs}"
        await asyncio.sleep(MS)


async def emulator_scans(server: Running, n: int) -> None:
    """Wait until the emulator has run ``n`` more scan cycles (so a refused command would
    have reached the registers by now)."""
    emu = emulator(server)
    target = emu.steps + n
    for _ in range(5000):
        if emu.steps >= target:
            return
        await asyncio.sleep(MS)
    raise AssertionError("the PLC emulator stopped scanning")


@contextlib.asynccontextmanager
async def jogging(
    ws: WsClient, arm: str = "front", jog: int = 1, release: bool = True
) -> AsyncIterator[list[bool]]:
    """Hold a jog button: the console repeats the Arms message at 20 Hz (hold-to-run) and
    sends the release (no jog, no target) when it is let go, unless ``release`` is False
    (the page froze)."""
    running = [True]

    async def repeat() -> None:
        while running[0]:
            await ws.send({"type": "Arms", f"{arm}_jog": jog})
            await asyncio.sleep(50 * MS)

    task = asyncio.create_task(repeat())
    try:
        yield running
    finally:
        running[0] = False
        await task
        if release and not ws.closed.is_set():
            await ws.send({"type": "Arms"})


def telemetry_angle(server: Running) -> float:
    t = emulator(server).telemetry()
    assert t is not None
    return t.front_arm_rad


async def test_arm_jog_then_socket_kill_returns_the_jog_to_zero(server: Running) -> None:
    ws = await holder(server)
    async with jogging(ws) as held:
        await registers_until(server, lambda r: r.front_arm_jog == 1, 3000, "jog in the register")
        held[0] = False
        t_kill = time.monotonic_ns()
        ws.conn.transport.abort()  # the network goes away mid-jog: no close handshake
    t_zero, _ = await registers_until(server, lambda r: r.front_arm_jog == 0, 2000, "jog back to 0")
    assert (t_zero - t_kill) / 1e9 <= WATCHDOG_S + PLC_POLL_S
    # held at the current angle: a target at the angle the PLC reported when it stopped
    await emulator_scans(server, 5)
    regs = await emulator(server).read_holding_commands()
    assert regs.front_arm_target_rad is not None
    assert abs(regs.front_arm_target_rad - telemetry_angle(server)) < math.radians(2)
    angle = telemetry_angle(server)
    await emulator_scans(server, 10)
    assert abs(telemetry_angle(server) - angle) < math.radians(0.2)  # the arm stays put


async def test_hidden_tab_and_stalled_jog_stop_the_arm(server: Running) -> None:
    ws = await holder(server)
    async with jogging(ws):
        await registers_until(server, lambda r: r.front_arm_jog == 1, 3000, "jog in the register")
        t = time.monotonic_ns()
        await ws.send({"type": "Visibility", "visible": False})
        t_zero, _ = await registers_until(server, lambda r: r.front_arm_jog == 0, 2000, "hidden tab stop")
    assert (t_zero - t) / 1e9 < WATCHDOG_S  # at once, not by the watchdog (the repeats go on)
    # The repeats kept coming after the operator loss: none moved the arm without a release.
    assert (await emulator(server).read_holding_commands()).front_arm_jog == 0
    await release_when_ready(ws, 1)
    async with jogging(ws, release=False):
        await registers_until(server, lambda r: r.front_arm_jog == 1, 3000, "jog after a release")
        await ws.send(drive(2, 0.0, deadman=False))  # keeps the link fresh, releases only the tracks
        # the jog's own repeats stop (the page froze) while other messages still arrive
    t_stall = time.monotonic_ns()  # the last repeat went out before this
    t_zero, _ = await registers_until(server, lambda r: r.front_arm_jog == 0, 2000, "watchdog stop")
    assert (t_zero - t_stall) / 1e9 <= WATCHDOG_S + PLC_POLL_S + 0.05
    await ws.close()


async def test_arm_jog_refused_during_tip_alarm_and_plc_fault(server: Running) -> None:
    ws = await holder(server)
    sim = server.runtime.sim
    assert sim is not None
    simulation = sim.simulation
    level = simulation.world
    steep = Ramp(-1e3, -1e3, 1e3, 1e3, math.radians(30.0), 0.0)  # the whole floor tilts 30 deg
    simulation.world = dataclasses.replace(level, ramps=(steep,))
    await ws.wait_for(lambda c: [e for e in c.of("SafetyEvent") if e["kind"] == "tip_alarm"], 3000, "tip")
    mark = len(ws.of("Error"))
    await ws.send({"type": "Arms", "front_jog": -1})
    err = await ws.wait_for(lambda c: [e for e in c.of("Error")[mark:] if e["msg_type"] == "Arms"], 2000)
    assert "tip alarm" in err[0]["reason"]
    await emulator_scans(server, 5)
    assert (await emulator(server).read_holding_commands()).front_arm_jog == 0

    simulation.world = level
    await ws.wait_for(lambda c: [e for e in c.of("SafetyEvent") if e["kind"] == "tip_clear"], 3000, "level")
    model = emulator(server).model
    assert isinstance(model, SimPlcModel)
    model.faults = int(PlcFault.FRONT_ARM)  # the PLC reports an arm drive fault
    await ws.wait_for(
        lambda c: (s := c.last("SafetyState")) and "plc FRONT_ARM fault" in s["reasons"], 3000, "plc fault"
    )
    mark = len(ws.of("Error"))
    await ws.send(drive(1, 0.0, deadman=False))
    await ws.send({"type": "Arms", "front_jog": 1})
    err = await ws.wait_for(lambda c: [e for e in c.of("Error")[mark:] if e["msg_type"] == "Arms"], 2000)
    assert "plc FRONT_ARM fault" in err[0]["reason"]
    await emulator_scans(server, 5)
    assert (await emulator(server).read_holding_commands()).front_arm_jog == 0
    await ws.close()


async def test_held_deadman_with_a_stall_needs_a_release_and_a_new_press(server: Running) -> None:
    ws = await holder(server)
    seq = await drive_for(ws, 0.5)
    await registers_until(server, lambda r: r.left_speed_mps > 0, 2000, "moving")
    await asyncio.sleep(350 * MS)  # the stall, with the deadman still held
    await registers_until(server, lambda r: r.left_speed_mps == 0, 2000, "stopped by the watchdog")
    history = server.runtime.sim.track_history  # type: ignore[union-attr]
    t_resume = time.monotonic_ns()
    seq = await drive_for(ws, 0.5, seq)  # the held deadman's next messages ...
    assert all(left == 0.0 for stamp, left, _ in history if stamp > t_resume)  # ... move nothing
    assert any("release the deadman" in e["reason"] for e in ws.of("Error"))
    await ws.send(drive(seq, deadman=False))
    await drive_for(ws, 0.5, seq + 1)
    await registers_until(server, lambda r: r.left_speed_mps > 0, 2000, "moving after release and press")
    await ws.close()


async def test_estop_from_speed_is_zero_on_the_next_write(server: Running) -> None:
    ws = await holder(server)
    driving = asyncio.create_task(drive_for(ws, 1.5, lin=0.5))
    await registers_until(server, lambda r: r.left_speed_mps >= 0.499, 3000, "0.5 m/s")
    seen: list[float] = []

    def record(r: PlcCommands) -> bool:
        if not seen or seen[-1] != r.left_speed_mps:
            seen.append(r.left_speed_mps)
        return r.left_speed_mps == 0

    await ws.send({"type": "EStop", "reason": "test"})
    await registers_until(server, record, 1000, "zero")
    # from full speed (the register's last ramp step may read 0.499) straight to zero: no ramp down
    assert len(seen) == 2 and seen[0] >= 0.499 and seen[1] == 0.0, seen
    await driving
    await ws.close()


async def test_compass_loss_limits_speed_and_refuses_stair_mode(server: Running) -> None:
    ws = await holder(server)
    sim = server.runtime.sim
    assert sim is not None
    sim.drop_compass()
    await ws.wait_for(
        lambda c: (s := c.last("SafetyState")) and any("compass lost" in r for r in s["reasons"]),
        3000,
        "lost",
    )
    limited = server.runtime.safety.config.attitude_lost_max_linear_mps
    assert ws.last("SafetyState")["max_linear_mps"] == limited  # type: ignore[index]
    t = time.monotonic_ns()
    await drive_for(ws, 1.0, lin=0.5)
    history = sim.track_history
    speeds = [left for stamp, left, _ in history if stamp > t]
    assert max(speeds) > 0.0 and max(speeds) <= limited + 1e-3
    mark = len(ws.of("Error"))
    await ws.send({"type": "StairMode", "on": True})
    err = await ws.wait_for(lambda c: [e for e in c.of("Error")[mark:] if e["msg_type"] == "StairMode"], 2000)
    assert "compass lost" in err[0]["reason"]
    sim.restore_compass()
    await ws.wait_for(
        lambda c: (s := c.last("SafetyState")) and not any("compass" in r for r in s["reasons"]),
        10_000,
        "back",
    )
    await ws.send({"type": "StairMode", "on": True})
    await ws.wait_for(lambda c: (s := c.last("SafetyState")) and s["stair_mode"], 2000, "stair mode on")
    await ws.close()


def test_driver_callbacks_never_raise_into_the_driver() -> None:
    mapper = Mapper(RobotConfig())
    rt = RobotRuntime(mapper, Hub(MapStream(lambda: mapper.grid)), SafetyConfig(), InfraredSettings())
    rt.on_scan(object())  # no fields at all: a bug upstream, not a crash of the laser driver
    rt.on_telemetry(None)
    assert rt.callback_errors == 2


def test_setpoints_wait_for_the_plc_to_report_its_watchdog_rearmed() -> None:
    now = [10**9]
    mapper = Mapper(RobotConfig())
    rt = RobotRuntime(
        mapper, Hub(MapStream(lambda: mapper.grid)), SafetyConfig(), InfraredSettings(), clock=lambda: now[0]
    )
    plc = SimPlc(Simulation(SimConfig(seed=0)), lambda: now[0])
    rt.attach_plc(plc)
    tripped = dataclasses.replace(plc.telemetry(), status=int(PlcStatus.WATCHDOG_TRIPPED))
    rt.on_telemetry(tripped)
    moving = TrackCommand(0.3, 0.3, heartbeat=True, enabled=True)
    rt.control_core.apply_tracks(moving)
    now[0] += 500_000_000  # long past the fixed re-arm hold
    rt.control_core.apply_tracks(moving)
    assert plc.left_mps == 0.0  # the PLC still says tripped: zero, so it can re-arm
    rt.on_telemetry(dataclasses.replace(tripped, status=0))
    rt.control_core.apply_tracks(moving)
    assert plc.left_mps == 0.3


class _ThreadNotingView:
    """A 3D view that notes on which thread each map frame arrives (the runtime's side of
    ``server.sinks.viz3d.Viz3D``: three thread-safe hand-offs)."""

    def __init__(self) -> None:
        self.maps: list[tuple[int, tuple[int, ...]]] = []

    def update_pose(self, pose: Pose2D) -> None:
        pass

    def update_scan(self, points_robot_xy: object) -> None:
        pass

    def update_map(self, frame: MapFrame) -> None:
        self.maps.append((threading.get_ident(), frame.occupancy.shape))


async def test_the_3d_view_map_is_composited_off_the_loop_once_a_second() -> None:
    now = [10**9]
    mapper = Mapper(RobotConfig())
    rt = RobotRuntime(
        mapper, Hub(MapStream(lambda: mapper.grid)), SafetyConfig(), InfraredSettings(), clock=lambda: now[0]
    )
    view = _ThreadNotingView()
    pts = np.zeros((0, 2))
    rt._feed_viz(view, Pose2D(0.0, 0.0, 0.0), pts)
    job = rt._viz_job
    assert job is not None
    await job
    g = mapper.grid
    assert view.maps == [(view.maps[0][0], (g.height, g.width))]
    assert view.maps[0][0] != threading.get_ident()  # a worker thread, not the loop
    rt._feed_viz(view, Pose2D(0.0, 0.0, 0.0), pts)  # within the second: no new copy
    assert rt._viz_job is job
    now[0] += 1_000_000_000
    rt._feed_viz(view, Pose2D(0.0, 0.0, 0.0), pts)
    assert rt._viz_job is not job and rt._viz_job is not None
    await rt._viz_job
    assert len(view.maps) == 2
