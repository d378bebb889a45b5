"""Adapters that let the drivers' emulators read the simulation.

``ScanFromSim`` is a ``drivers.laser.scenes.ScanSource`` and ``AttitudeFromSim`` a
``drivers.compass.types.AttitudeSource``; both sample the simulation's latest physics step
(at most one step old), whatever ``now_ns`` the emulator passes.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from sim.simulation import Simulation

#: Compass rate of the paper's experiments (frames per second).
COMPASS_RATE_HZ = 12.0


class ScanFromSim:
    """All 769 URG step values from the simulated laser; ``on_scan`` (if given) is called
    after each scan is taken (e.g. to record the true hits for map scoring)."""

    def __init__(self, sim: Simulation, on_scan: Callable[[], None] | None = None) -> None:
        self.sim = sim
        self.on_scan = on_scan

    def ranges_mm(self, now_ns: int) -> npt.NDArray[np.uint32]:
        del now_ns
        ranges = self.sim.laser_ranges_mm()
        if self.on_scan is not None:
            self.on_scan()
        return ranges


class AttitudeFromSim:
    """(yaw, pitch, roll) from the simulated compass."""

    def __init__(self, sim: Simulation) -> None:
        self.sim = sim

    def attitude(self, now_ns: int) -> tuple[float, float, float]:
        del now_ns
        return self.sim.compass_reading()
