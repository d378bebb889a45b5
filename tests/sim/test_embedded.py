"""EmbeddedSim: the real drivers read the simulated robot over ptys; fault hooks work."""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from pathlib import Path

from drivers.compass.driver import CompassDriver
from drivers.compass.types import CompassMsg
from drivers.laser.driver import LaserDriver
from drivers.laser.messages import LaserScanMsg
from drivers.plc.driver import PlcDriver
from drivers.plc.messages import PlcStatus, PlcTelemetry
from drivers.state import DeviceState, LinkState
from sim.embedded import EmbeddedSim
from sim.simulation import SimConfig
from tests.util import MS


class Listener:
    """Collects what the drivers deliver and wakes waiters."""

    def __init__(self) -> None:
        self.scans: list[LaserScanMsg] = []
        self.compass: list[CompassMsg] = []
        self.telemetry: list[PlcTelemetry] = []
        self.states: list[DeviceState] = []
        self.changed = asyncio.Event()

    def on_scan(self, scan: LaserScanMsg) -> None:
        self.scans.append(scan)
        self.changed.set()

    def on_compass(self, msg: CompassMsg) -> None:
        self.compass.append(msg)
        self.changed.set()

    def on_telemetry(self, telemetry: PlcTelemetry) -> None:
        self.telemetry.append(telemetry)
        self.changed.set()

    def on_state(self, state: DeviceState) -> None:
        self.states.append(state)
        self.changed.set()

    async def wait_for(self, cond: Callable[[], bool], timeout_ms: float = 5000) -> None:
        async def loop() -> None:
            while not cond():
                self.changed.clear()
                await self.changed.wait()

        await asyncio.wait_for(loop(), timeout_ms * MS)


async def test_drivers_read_the_sim_and_the_plc_drives_it() -> None:
    async with EmbeddedSim(SimConfig(seed=3), compass_format="nmea") as sim:
        assert Path(sim.laser_url).is_symlink() and Path(sim.compass_url).is_symlink()  # noqa: ASYNC240
        ears = Listener()
        laser = LaserDriver(sim.laser_url, ears, mode="MD", cluster=3)
        compass = CompassDriver(sim.compass_url, "nmea", ears)
        plc = PlcDriver(sim.plc_url, sim.register_map, ears)
        await laser.start()
        await compass.start()
        await plc.start()
        try:
            await ears.wait_for(
                lambda: len(ears.scans) >= 3 and len(ears.compass) >= 3 and len(ears.telemetry) >= 3
            )
            scan = ears.scans[-1]
            assert (scan.first_step, scan.cluster, len(scan.ranges_mm)) == (44, 3, 228)
            start = sim.true_pose()
            # From (2.3, 2.2): nothing ahead within 5.6 m (no-echo code 0); the corridor's
            # upper wall 1.2 m to the left (steps 638..640 are cluster 198).
            assert int(scan.ranges_mm[(384 - 44) // 3]) == 0
            assert abs(int(scan.ranges_mm[198]) - 1200) < 40
            assert math.isclose(ears.compass[-1].yaw_rad, start.theta_rad, abs_tol=math.radians(8))
            plc.set_enabled(True)
            plc.set_heartbeat(True)
            # The PLC's watchdog re-arms on a live heartbeat with zero setpoints first.
            await ears.wait_for(lambda: not ears.telemetry[-1].status & PlcStatus.WATCHDOG_TRIPPED)
            plc.set_tracks(0.3, 0.3)
            await ears.wait_for(lambda: sim.true_pose().x_m > start.x_m + 0.2)
            moved = ears.telemetry[-1]
            assert moved.left_count > 0 and moved.right_count > 0
            # Operator lost: the heartbeat stops, the PLC watchdog stops the tracks.
            plc.set_heartbeat(False)
            await ears.wait_for(lambda: bool(ears.telemetry[-1].status & PlcStatus.WATCHDOG_TRIPPED))
            await ears.wait_for(lambda: sim.simulation.robot.left_speed_mps == 0.0)
        finally:
            await plc.close()
            await compass.close()
            await laser.stop()


async def test_laser_drop_and_restore_under_a_running_driver() -> None:
    async with EmbeddedSim(SimConfig(seed=4)) as sim:
        ears = Listener()
        laser = LaserDriver(sim.laser_url, ears, mode="MD", cluster=3)
        await laser.start()
        try:
            await ears.wait_for(lambda: len(ears.scans) >= 2)
            sim.faults.drop_laser()
            assert sim.faults.active() == ["laser_dropped"]
            await ears.wait_for(lambda: bool(ears.states) and ears.states[-1].link is LinkState.FAULTED)
            count = len(ears.scans)
            sim.faults.restore_laser()
            assert sim.faults.active() == []
            await ears.wait_for(lambda: len(ears.scans) >= count + 2)
        finally:
            await laser.stop()


async def test_plc_stall_and_resume() -> None:
    async with EmbeddedSim(SimConfig(seed=5)) as sim:
        ears = Listener()
        plc = PlcDriver(sim.plc_url, sim.register_map, ears, timeout_s=0.1)
        await plc.start()
        try:
            await ears.wait_for(lambda: len(ears.telemetry) >= 2)
            sim.faults.stall_plc()
            assert sim.faults.active() == ["plc_stalled"]
            await ears.wait_for(lambda: bool(ears.states) and ears.states[-1].link is LinkState.FAULTED)
            count = len(ears.telemetry)
            sim.faults.resume_plc()
            await ears.wait_for(lambda: len(ears.telemetry) >= count + 2)
        finally:
            await plc.close()
    assert not Path(sim.laser_url).exists()  # noqa: ASYNC240  (the private link folder is gone)


async def test_compass_drop_and_restore() -> None:
    async with EmbeddedSim(SimConfig(seed=6), compass_format="xsens-mtdata2") as sim:
        ears = Listener()
        compass = CompassDriver(sim.compass_url, "xsens-mtdata2", ears)
        await compass.start()
        try:
            await ears.wait_for(lambda: len(ears.compass) >= 2)
            sim.faults.drop_compass()
            assert sim.faults.active() == ["compass_dropped"]
            await ears.wait_for(lambda: bool(ears.states) and ears.states[-1].link is LinkState.FAULTED)
            count = len(ears.compass)
            sim.faults.restore_compass()
            await ears.wait_for(lambda: len(ears.compass) >= count + 2)
            yaw = ears.compass[-1].yaw_rad
            assert math.isclose(yaw, sim.true_pose().theta_rad, abs_tol=math.radians(8))
        finally:
            await compass.close()


async def test_map_from_the_driven_laser_scores_against_the_walls() -> None:
    from mapping.mapper import Mapper
    from mapping.preprocess import preprocess_urg
    from sim.evaluate import robot_config_for

    config = SimConfig(seed=7)
    async with EmbeddedSim(config) as sim:
        ears = Listener()
        laser = LaserDriver(sim.laser_url, ears, mode="MD", cluster=3)
        await laser.start()
        try:
            await ears.wait_for(lambda: len(ears.scans) >= 8)
        finally:
            await laser.stop()
        robot = robot_config_for(config, "odometry")
        mapper = Mapper(robot)
        for s in ears.scans:
            mapper.on_scan(
                preprocess_urg(s.ranges_mm, s.first_step, s.cluster, s.host_stamp_ns, robot.preprocess)
            )
        precision, recall = sim.map_scores(mapper.grid)
        assert precision > 0.9 and recall > 0.8
        assert sim.true_pose_in_map() == sim.true_pose().relative_to(sim.start_pose)
        # A map shifted by half a metre scores badly: the scores can fail.
        from mapping.types import Pose2D

        bad = sim.map_scores(mapper.grid, Pose2D(0.5, 0.5, 0.0).compose(sim.start_pose.inverse()))
        assert bad[0] < 0.5
