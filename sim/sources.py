"""Adapters that let the drivers' emulators read the simulation.

``ScanFromSim`` is a ``drivers.laser_scenes.ScanSource`` and ``AttitudeFromSim`` a
``drivers.compass_types.AttitudeSource``; both sample the simulation's latest physics step
(at most one step old), whatever ``now_ns`` the emulator passes.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from sim.simulation import Simulation

#: Compass rate of the paper's experiments (frames per second).
COMPASS_RATE_HZ = 12.0


class ScanFromSim:
    """All 769 URG step values from the simulated laser."""

    def __init__(self, sim: Simulation) -> None:
        self.sim = sim

    def ranges_mm(self, now_ns: int) -> npt.NDArray[np.uint32]:
        del now_ns
        return self.sim.laser_ranges_mm()


class AttitudeFromSim:
    """(yaw, pitch, roll) from the simulated compass."""

    def __init__(self, sim: Simulation) -> None:
        self.sim = sim

    def attitude(self, now_ns: int) -> tuple[float, float, float]:
        del now_ns
        return self.sim.compass_reading()
