"""The PLC program's safety logic (heartbeat watchdog, e-stop latch, enable), with an
injected clock, and the emulator applying it to the arms over a real pty."""

from __future__ import annotations

import asyncio
import math
from dataclasses import replace

from drivers.plc.driver import PlcDriver, PlcListener
from drivers.plc.emulator import IntegratingModel, PlcEmulator
from drivers.plc.messages import PlcCommands
from drivers.plc.registers import PlcRegisterMap
from drivers.plc.safety_logic import PlcSafetyLogic
from tests.util import MS

MS_NS = 1_000_000


class Clock:
    def __init__(self) -> None:
        self.now = 5_000 * MS_NS

    def __call__(self) -> int:
        return self.now


JOGGING = PlcCommands(
    left_speed_mps=0.3,
    right_speed_mps=0.3,
    front_arm_jog=1,
    rear_arm_target_rad=0.5,
    enabled=True,
)


def armed_logic(clock: Clock) -> PlcSafetyLogic:
    logic = PlcSafetyLogic(250, clock)
    logic.gate(PlcCommands(enabled=True, heartbeat=1))
    clock.now += 20 * MS_NS
    logic.gate(PlcCommands(enabled=True, heartbeat=2))  # live heartbeat at rest: re-armed
    assert not logic.watchdog_tripped
    return logic


def test_heartbeat_loss_stops_tracks_and_jogs_and_holds_the_arms() -> None:
    clock = Clock()
    logic = armed_logic(clock)
    moving = logic.gate(_with(JOGGING, 3))
    assert (moving.left_speed_mps, moving.front_arm_jog, moving.rear_arm_target_rad) == (0.3, 1, 0.5)
    clock.now += 240 * MS_NS
    assert logic.gate(_with(JOGGING, 3)).front_arm_jog == 1  # within the timeout
    clock.now += 20 * MS_NS  # 260 ms without a heartbeat change
    out = logic.gate(_with(JOGGING, 3))
    assert logic.watchdog_tripped
    assert (out.left_speed_mps, out.right_speed_mps) == (0.0, 0.0)
    assert (out.front_arm_jog, out.rear_arm_jog) == (0, 0)
    assert (out.front_arm_target_rad, out.rear_arm_target_rad) == (None, None)  # hold where they are


def test_rearm_needs_a_live_heartbeat_with_tracks_and_jogs_at_rest() -> None:
    clock = Clock()
    logic = armed_logic(clock)
    clock.now += 300 * MS_NS
    logic.gate(_with(JOGGING, 2))
    assert logic.watchdog_tripped
    # the link comes back with a stale jog in the register: still tripped
    tracks_zero_jog_set = PlcCommands(front_arm_jog=-1, enabled=True, heartbeat=3)
    assert logic.gate(tracks_zero_jog_set).front_arm_jog == 0
    assert logic.watchdog_tripped
    logic.gate(PlcCommands(enabled=True, heartbeat=4))
    assert not logic.watchdog_tripped
    assert logic.gate(_with(JOGGING, 5)).front_arm_jog == 1


def test_estop_latches_until_disabled() -> None:
    clock = Clock()
    logic = armed_logic(clock)
    out = logic.gate(PlcCommands(front_arm_jog=1, enabled=True, estop=True, heartbeat=3))
    assert out.front_arm_jog == 0 and out.estop and logic.estop_latched
    assert logic.gate(_with(JOGGING, 4)).left_speed_mps == 0.0  # still latched
    logic.gate(PlcCommands(enabled=False, heartbeat=5))
    assert not logic.estop_latched


def _with(cmds: PlcCommands, heartbeat: int) -> PlcCommands:
    return replace(cmds, heartbeat=heartbeat)


async def test_emulator_stops_a_jogging_arm_when_the_heartbeat_stops() -> None:
    rmap = PlcRegisterMap()
    model = IntegratingModel(ir_distances_m=(1.0,) * rmap.ir_count, adc=rmap.adc)
    async with PlcEmulator(rmap, model) as emu, PlcDriver(emu.url, rmap, PlcListener(), poll_hz=50.0) as drv:
        drv.set_enabled(True)
        drv.set_heartbeat(True)
        for _ in range(3000):  # re-armed: a live heartbeat at rest
            if not emu.watchdog_tripped:
                break
            await asyncio.sleep(MS)
        assert not emu.watchdog_tripped
        drv.set_arms(None, None, front_jog=1)
        start = model.front_arm_rad
        for _ in range(3000):
            if model.front_arm_rad > start + math.radians(1):
                break
            await asyncio.sleep(MS)
        assert model.front_arm_rad > start + math.radians(1)  # jogging
        drv.set_heartbeat(False)  # the PC is gone; the jog stays in the register
        for _ in range(3000):
            if emu.watchdog_tripped:
                break
            await asyncio.sleep(MS)
        assert emu.watchdog_tripped
        assert (await emu.read_holding_commands()).front_arm_jog == 1
        angle = model.front_arm_rad
        steps = emu.steps
        for _ in range(3000):
            if emu.steps >= steps + 10:
                break
            await asyncio.sleep(MS)
        assert model.front_arm_rad == angle  # the arm holds where it was
