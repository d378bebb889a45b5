"""The PLC driver against the real pymodbus server of the PLC emulator, over ptys and TCP."""

from __future__ import annotations

import asyncio
import itertools
import math
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import pytest

from drivers.plc.driver import PlcDriver, PlcListener
from drivers.plc.emulator import IntegratingModel, PlcEmulator
from drivers.plc.gps import GpsFix
from drivers.plc.infrared import counts_to_reading
from drivers.plc.messages import PlcCommands, PlcStatus, PlcTelemetry
from drivers.plc.registers import PlcRegisterMap, RegisterRef
from drivers.state import DeviceState, LinkState
from tests.util import MS

WAIT_S = 3000 * MS
GGA = "$GPGGA,184353.07,1929.045,S,02410.506,E,1,04,2.6,100.00,M,-33.9,M,,0000*6D"


class Recorder(PlcListener):
    def __init__(self) -> None:
        self.telemetry: list[PlcTelemetry] = []
        self.states: list[DeviceState] = []
        self.changed = asyncio.Event()

    def on_telemetry(self, telemetry: PlcTelemetry) -> None:
        self.telemetry.append(telemetry)
        self.changed.set()

    def on_state(self, state: DeviceState) -> None:
        self.states.append(state)
        self.changed.set()

    async def wait_for(self, predicate: Callable[[], bool], timeout_s: float = WAIT_S) -> None:
        async def loop() -> None:
            while not predicate():
                self.changed.clear()
                await self.changed.wait()

        await asyncio.wait_for(loop(), timeout_s)

    def armed(self) -> bool:
        return bool(self.telemetry) and not self.last.status & PlcStatus.WATCHDOG_TRIPPED

    @property
    def last(self) -> PlcTelemetry:
        return self.telemetry[-1]

    async def next_polls(self, n: int) -> None:
        target = len(self.telemetry) + n
        await self.wait_for(lambda: len(self.telemetry) >= target)


async def test_a_command_goes_out_with_the_next_poll() -> None:
    rmap = PlcRegisterMap()
    async with PlcEmulator(rmap) as emu:
        drv = PlcDriver(emu.url, rmap, Recorder())
        assert await drv.connect()
        drv.set_enabled(True)
        drv.set_tracks(0.3, -0.25)
        drv.set_arms(math.radians(20.0), None, 0, -1)
        drv.set_camera(3)
        await drv.poll_once()
        cmds = await emu.read_holding_commands()  # the holding registers right after one poll
        assert (cmds.left_speed_mps, cmds.right_speed_mps) == (0.3, -0.25)
        assert cmds.front_arm_target_rad == pytest.approx(math.radians(20.0))
        assert cmds.rear_arm_target_rad is None and cmds.rear_arm_jog == -1
        assert cmds.camera == 3 and cmds.enabled and not cmds.estop
        assert cmds.heartbeat == 0  # heartbeat not running yet
        drv.set_heartbeat(True)
        await drv.poll_once()
        await drv.poll_once()
        assert (await emu.read_holding_commands()).heartbeat == 2
        await drv.close()


async def test_a_changed_command_is_written_between_polls() -> None:
    rmap = PlcRegisterMap()
    # A slow poll (every 2 s), so that a loaded machine cannot make the next regular poll
    # deliver the setpoint before the immediate write does.
    async with PlcEmulator(rmap) as emu, PlcDriver(emu.url, rmap, Recorder(), poll_hz=0.5) as drv:
        drv.set_enabled(True)
        for _ in range(5000):
            if drv.polls >= 1:
                break
            await asyncio.sleep(MS)
        polls = drv.polls
        drv.set_tracks(0.2, 0.1)
        for _ in range(3000):
            cmds = await emu.read_holding_commands()
            if cmds.left_speed_mps == 0.2:
                break
            await asyncio.sleep(MS)
        # The setpoint reached the PLC's registers before the next poll tick (0.5 Hz here).
        assert (cmds.left_speed_mps, cmds.right_speed_mps) == (0.2, 0.1)
        assert drv.polls == polls and drv.immediate_writes >= 1


async def test_telemetry_is_read_and_decoded_over_tcp() -> None:
    rmap = PlcRegisterMap(ir_count=4)
    fix = GpsFix(0, 48.1173, 11.5167, True, 1, satellites=7, altitude_m=545.4, source="registers")
    model = IntegratingModel(ir_distances_m=(0.3, 0.6, 1.2, 3.0), adc=rmap.adc, gps=fix)
    rec = Recorder()
    emu = PlcEmulator(rmap, model)
    await emu.start(listen="tcp://127.0.0.1:0")
    try:
        async with PlcDriver(emu.url, rmap, rec, poll_hz=50.0) as drv:
            drv.set_enabled(True)
            drv.set_heartbeat(True)
            await rec.wait_for(
                lambda: bool(rec.telemetry) and not rec.last.status & PlcStatus.WATCHDOG_TRIPPED
            )
            drv.set_tracks(0.5, 0.25)
            await rec.wait_for(lambda: rec.last.left_speed_mps == 0.5 and rec.last.left_count > 200)
            t = rec.last
            assert t.right_speed_mps == 0.25
            assert t.right_count == pytest.approx(t.left_count / 2, abs=40)
            assert t.status & PlcStatus.ENABLED and t.status & PlcStatus.TRACKS_MOVING
            readings = [counts_to_reading(c, rmap.adc) for c in t.ir_counts]
            assert [r.status for r in readings] == ["in_range", "in_range", "in_range", "too_far"]
            for r, d in zip(readings[:3], (0.3, 0.6, 1.2), strict=True):
                assert r.distance_m == pytest.approx(d, abs=0.03)
            await rec.wait_for(lambda: rec.last.gps is not None)
            gps = rec.last.gps
            assert gps is not None and gps.source == "registers" and gps.valid
            assert (gps.latitude_deg, gps.longitude_deg) == pytest.approx((48.1173, 11.5167), abs=1e-7)
            assert gps.altitude_m == pytest.approx(545.4) and gps.satellites == 7
            assert drv.state.link == LinkState.CONNECTED
            assert drv.state.message_rate_hz > 20.0 or drv.polls < 20
    finally:
        await emu.close()


async def test_encoder_counts_wrap_at_32_bits() -> None:
    rmap = PlcRegisterMap()
    model = IntegratingModel(left_count=2**32 - 300, right_count=150, counts_per_m=10000.0)
    rec = Recorder()
    async with PlcEmulator(rmap, model) as emu, PlcDriver(emu.url, rmap, rec, poll_hz=50.0) as drv:
        drv.set_enabled(True)
        drv.set_heartbeat(True)
        await rec.wait_for(rec.armed)
        drv.set_tracks(0.5, -0.5)  # +5000 counts/s left, -5000 right: both wrap quickly
        await rec.wait_for(lambda: 1000 < rec.last.left_count < 2**31 and rec.last.right_count > 2**31)
        drv.set_tracks(0.0, 0.0)
        counts = [(t.left_count, t.right_count) for t in rec.telemetry]
    assert all(0 <= c < 2**32 for pair in counts for c in pair)
    steps_left = [(b[0] - a[0]) % 2**32 for a, b in itertools.pairwise(counts)]
    steps_right = [(a[1] - b[1]) % 2**32 for a, b in itertools.pairwise(counts)]
    assert all(s < 2000 for s in steps_left)  # modular differences stay small across the wrap
    assert all(s < 2000 for s in steps_right)
    assert sum(steps_left) > 300


async def test_modbus_exception_is_a_fault_and_polling_goes_on() -> None:
    served = PlcRegisterMap()
    telemetry = dict(served.telemetry)
    telemetry["rear_arm_ddeg"] = RegisterRef(3, 90)  # beyond what the PLC has
    wrong = PlcRegisterMap(telemetry=telemetry)
    rec = Recorder()
    async with PlcEmulator(served) as emu, PlcDriver(emu.url, wrong, rec, poll_hz=50.0) as drv:
        await rec.wait_for(lambda: drv.state.link == LinkState.FAULTED)
        error = drv.state.last_error or ""
        assert "unit 3" in error and "Modbus exception 2 (illegal data address)" in error
        assert rec.telemetry == []
        await asyncio.sleep(100 * MS)
        assert drv.state.link == LinkState.FAULTED and drv.state.reconnects == 0


async def test_a_refused_command_does_not_stop_telemetry() -> None:
    served = PlcRegisterMap()
    commands = dict(served.commands)
    commands["arm_mode"] = RegisterRef(3, 40)  # the arm PLC has no such register
    wrong = PlcRegisterMap(commands=commands)
    rec = Recorder()
    async with PlcEmulator(served) as emu, PlcDriver(emu.url, wrong, rec, poll_hz=50.0) as drv:
        drv.set_enabled(True)
        drv.set_camera(2)
        await rec.wait_for(lambda: len(rec.telemetry) >= 5)
        assert drv.state.link == LinkState.FAULTED
        assert "unit 3 write registers 40..40: Modbus exception 2" in (drv.state.last_error or "")
        cmds = emu.commands()
        assert cmds.enabled and cmds.camera == 2  # the other units' commands went out


async def test_timeouts_fault_the_link_and_it_recovers() -> None:
    rmap = PlcRegisterMap()
    rec = Recorder()
    async with PlcEmulator(rmap) as emu:
        drv = PlcDriver(
            emu.url, rmap, rec, poll_hz=50.0, timeout_s=0.05, backoff_min_s=0.02, backoff_max_s=0.05
        )
        async with drv:
            await rec.wait_for(lambda: len(rec.telemetry) >= 3)
            emu.stall()
            await rec.wait_for(lambda: drv.state.link == LinkState.FAULTED)
            assert "no answer within 50 ms" in (drv.state.last_error or "")
            emu.resume()
            n = len(rec.telemetry)
            await rec.wait_for(lambda: len(rec.telemetry) > n + 2 and drv.state.link == LinkState.CONNECTED)
            assert drv.state.reconnects >= 1


async def test_absent_device_and_absent_unit(tmp_path: Path) -> None:
    rmap = PlcRegisterMap()
    rec = Recorder()
    missing = str(tmp_path / "ttyPLC")
    async with PlcDriver(missing, rmap, rec, backoff_min_s=0.02) as drv:
        await rec.wait_for(lambda: drv.state.link == LinkState.FAULTED)
        assert f"cannot open {missing}" in (drv.state.last_error or "")
    rec = Recorder()
    async with PlcEmulator(rmap) as emu:
        emu.set_absent(3)
        async with PlcDriver(emu.url, rmap, rec, timeout_s=0.05, backoff_min_s=0.02) as drv:
            await rec.wait_for(lambda: drv.state.link == LinkState.FAULTED)
            error = drv.state.last_error or ""
            assert error.startswith("unit 3 ") and "no answer within 50 ms" in error
            emu.set_absent(3, False)
            await rec.wait_for(lambda: len(rec.telemetry) >= 2)


async def test_gps_unit_can_be_left_out() -> None:
    rmap = PlcRegisterMap(gps="none", gps_poll_divider=1)
    rec = Recorder()
    async with PlcEmulator(rmap) as emu:
        emu.set_absent(4)
        async with PlcDriver(emu.url, rmap, rec, poll_hz=50.0, timeout_s=0.05) as drv:
            await rec.wait_for(lambda: len(rec.telemetry) >= 5)
            assert drv.state.link == LinkState.CONNECTED and rec.last.gps is None


async def test_gps_from_forwarded_nmea_text() -> None:
    rmap = PlcRegisterMap(gps="nmea", gps_poll_divider=2)
    rec = Recorder()
    async with PlcEmulator(rmap, nmea_text=lambda: GGA) as emu, PlcDriver(emu.url, rmap, rec, poll_hz=50.0):
        await rec.wait_for(lambda: bool(rec.telemetry) and rec.last.gps is not None)
    gps = rec.last.gps
    assert gps is not None and gps.source == "nmea" and gps.fix_quality == 1
    assert gps.latitude_deg == pytest.approx(-19.484083333) and gps.longitude_deg == pytest.approx(24.1751)


async def test_watchdog_stops_the_tracks_and_needs_a_zero_setpoint_to_rearm() -> None:
    rmap = PlcRegisterMap(watchdog_timeout_ms=100)
    rec = Recorder()
    async with PlcEmulator(rmap) as emu, PlcDriver(emu.url, rmap, rec, poll_hz=50.0) as drv:
        drv.set_enabled(True)
        drv.set_tracks(0.4, 0.4)
        await rec.next_polls(5)
        assert rec.last.left_speed_mps == 0.0  # power-up: tripped until a heartbeat is seen
        assert rec.last.status & PlcStatus.WATCHDOG_TRIPPED
        drv.set_heartbeat(True)
        await rec.next_polls(5)
        assert rec.last.left_speed_mps == 0.0  # live heartbeat but a stale non-zero setpoint
        drv.set_tracks(0.0, 0.0)
        await rec.wait_for(lambda: not rec.last.status & PlcStatus.WATCHDOG_TRIPPED)
        drv.set_tracks(0.4, 0.4)
        await rec.wait_for(lambda: rec.last.left_speed_mps == 0.4)
        drv.set_heartbeat(False)  # operator lost: the supervisor stops the heartbeat
        # units are read one after the other, so wait until both show the trip
        await rec.wait_for(
            lambda: rec.last.left_speed_mps == 0.0 and bool(rec.last.status & PlcStatus.WATCHDOG_TRIPPED)
        )
        assert emu.commands().left_speed_mps == 0.4  # the setpoint is still there; the PLC ignores it
        drv.set_heartbeat(True)
        await rec.next_polls(5)
        assert rec.last.left_speed_mps == 0.0


async def test_estop_latches_until_enable_is_cleared() -> None:
    rmap = PlcRegisterMap()
    rec = Recorder()
    async with PlcEmulator(rmap) as emu, PlcDriver(emu.url, rmap, rec, poll_hz=50.0) as drv:
        drv.set_enabled(True)
        drv.set_heartbeat(True)
        await rec.wait_for(rec.armed)
        drv.set_tracks(0.2, 0.2)
        drv.set_arms(None, None, 1, 1)
        await rec.wait_for(lambda: rec.last.left_speed_mps == 0.2)
        drv.set_estop(True)
        await rec.wait_for(lambda: bool(rec.last.status & PlcStatus.ESTOP))
        assert rec.last.left_speed_mps == 0.0 and not rec.last.status & PlcStatus.ENABLED
        arm = rec.last.front_arm_rad
        drv.set_estop(False)
        await rec.next_polls(5)
        assert rec.last.status & PlcStatus.ESTOP and rec.last.front_arm_rad == pytest.approx(arm, abs=1e-3)
        drv.set_enabled(False)
        await rec.wait_for(lambda: not rec.last.status & PlcStatus.ESTOP)
        drv.set_enabled(True)
        await rec.wait_for(lambda: rec.last.left_speed_mps == 0.2)
        assert emu.commands().enabled


def test_driver_refuses_impossible_commands() -> None:
    drv = PlcDriver("/dev/null", PlcRegisterMap(max_track_speed_mm_s=1000), PlcListener())
    with pytest.raises(ValueError, match="left_mps"):
        drv.set_tracks(1.5, 0.0)
    with pytest.raises(ValueError, match="right_mps=nan"):
        drv.set_tracks(0.0, math.nan)
    with pytest.raises(ValueError, match="camera"):
        drv.set_camera(4)
    with pytest.raises(ValueError, match="jog"):
        drv.set_arms(None, None, 2, 0)
    assert drv.commands.left_speed_mps == 0.0


async def test_model_output_the_registers_cannot_carry_is_reported() -> None:
    rmap = PlcRegisterMap()

    class Runaway(IntegratingModel):
        def step(self, commands: PlcCommands, dt_s: float) -> PlcTelemetry:
            t = super().step(commands, dt_s)
            return replace(t, left_speed_mps=40.0) if dt_s > 0 else t  # the first write is at dt 0

    emu = PlcEmulator(rmap, Runaway())
    async with emu:
        rec = Recorder()
        async with PlcDriver(emu.url, rmap, rec, poll_hz=50.0):
            await rec.wait_for(lambda: emu.last_error is not None and len(rec.telemetry) >= 3)
    assert "left_speed_mm_s" in (emu.last_error or "")
    assert all(t.left_speed_mps == 0.0 for t in rec.telemetry)  # the last good values stay


async def test_one_lost_reply_is_retried_without_faulting_the_link() -> None:
    rmap = PlcRegisterMap()
    replies = 0

    def drop_one(direction: str, data: bytes) -> bytes | None:
        nonlocal replies
        if direction == "from_device":
            replies += 1
            if replies == 6:  # swallow one reply once the link is up
                return b""
        return None

    rec = Recorder()
    async with PlcEmulator(rmap) as emu:
        emu.set_tap(drop_one)
        async with PlcDriver(emu.url, rmap, rec, 50.0, timeout_s=0.05) as drv:
            await rec.wait_for(lambda: drv.lost_replies == 1 and len(rec.telemetry) >= 8)
            assert all(s.link != LinkState.FAULTED for s in rec.states)
            assert drv.state.link == LinkState.CONNECTED
