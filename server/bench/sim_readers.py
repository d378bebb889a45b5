"""The child process of the ``sim`` bench section: the real drivers reading an EmbeddedSim.

``python -m server.bench.sim_readers LASER_URL COMPASS_URL PLC_URL SECONDS`` connects the
laser (MD, cluster 3), compass (hmr3000) and PLC (20 Hz) drivers to the simulator's ptys,
drives the simulated robot forward, and prints the number of scans received. It runs in
its own process so that the section measures the simulator's CPU alone. It commands the
PLC driver directly (no safety supervisor) because its bus is the simulator's emulator,
started by the section itself; ``tests/test_imports.py`` lists it as such an exception.
"""

from __future__ import annotations

import asyncio
import sys

from drivers.compass.driver import CompassDriver, CompassListener
from drivers.compass.types import CompassMsg
from drivers.laser.driver import LaserDriver, LaserListener
from drivers.laser.messages import LaserScanMsg
from drivers.plc.driver import PlcDriver, PlcListener
from drivers.plc.registers import PlcRegisterMap


class _Ears(LaserListener, CompassListener, PlcListener):
    def __init__(self) -> None:
        self.scans = 0

    def on_scan(self, scan: LaserScanMsg) -> None:
        self.scans += 1

    def on_compass(self, msg: CompassMsg) -> None:
        pass


async def read(laser_url: str, compass_url: str, plc_url: str, seconds: float) -> int:
    """Read the three devices for ``seconds`` while driving; return the scans received."""
    ears = _Ears()
    laser = LaserDriver(laser_url, ears, mode="MD", cluster=3)
    compass = CompassDriver(compass_url, "hmr3000", ears)
    plc = PlcDriver(plc_url, PlcRegisterMap(), ears)
    for driver in (laser, compass, plc):
        await driver.start()
    try:
        plc.set_enabled(True)
        plc.set_heartbeat(True)
        await asyncio.sleep(0.5)
        plc.set_tracks(0.2, 0.25)
        await asyncio.sleep(seconds)
    finally:
        await plc.close()
        await compass.close()
        await laser.stop()
    return ears.scans


if __name__ == "__main__":
    laser_url, compass_url, plc_url, seconds = sys.argv[1:5]
    print(asyncio.run(read(laser_url, compass_url, plc_url, float(seconds))), flush=True)
