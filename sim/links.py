"""How sensor samples travel from a ``Simulation`` to the mapper in headless runs.

``direct_links`` hands over typed values (the laser reply cut and clustered as the URG
emulator does it, encoder counts wrapped to unsigned 32 bits as the PLC registers hold
them). ``sim.byte_links.byte_links`` pushes the same samples through the device emulators'
bytes and the drivers' parsers instead (the ``sim-eval`` default).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

from drivers.laser.emulator import cluster_values
from mapping.types import CompassSample, EncoderSample
from sim.sensors import URG_FIRST_VALID, URG_LAST_VALID
from sim.simulation import Simulation

#: The paper's laser request: steps 44..725 grouped by 3 (228 points).
SCAN_FIRST_STEP = URG_FIRST_VALID
SCAN_LAST_STEP = URG_LAST_VALID
SCAN_CLUSTER = 3


@dataclass(frozen=True, slots=True)
class SimScan:
    """A laser reply with the fields of ``drivers.laser.driver.LaserScanMsg``."""

    host_stamp_ns: int
    device_stamp_ms: int
    first_step: int
    last_step: int
    cluster: int
    ranges_mm: npt.NDArray[np.uint32]


class SensorLinks(Protocol):
    """One call per sampling instant; ``now_ns`` is the simulation time."""

    def tracks(self, left_mps: float, right_mps: float) -> None:
        """The operator's track command, on its way to the PLC."""
        ...

    def encoders(self, now_ns: int) -> EncoderSample: ...

    def compass(self, now_ns: int) -> list[CompassSample]: ...

    def scan(self, now_ns: int) -> SimScan | None: ...


def wrap_uint32(count: int) -> int:
    """A counter as the PLC's 32-bit register pair holds it (``PlcTelemetry`` counts)."""
    return count % 2**32


class _DirectLinks:
    def __init__(self, sim: Simulation) -> None:
        self.sim = sim

    def tracks(self, left_mps: float, right_mps: float) -> None:
        self.sim.command_tracks(left_mps, right_mps)

    def encoders(self, now_ns: int) -> EncoderSample:
        left, right = self.sim.encoder_counts()
        return EncoderSample(now_ns, wrap_uint32(left), wrap_uint32(right))

    def compass(self, now_ns: int) -> list[CompassSample]:
        return [CompassSample(now_ns, *self.sim.compass_reading())]

    def scan(self, now_ns: int) -> SimScan | None:
        full = self.sim.laser_ranges_mm()
        ranges = cluster_values(full, SCAN_FIRST_STEP, SCAN_LAST_STEP, SCAN_CLUSTER)
        device_ms = (now_ns // 1_000_000) % (1 << 24)
        return SimScan(now_ns, device_ms, SCAN_FIRST_STEP, SCAN_LAST_STEP, SCAN_CLUSTER, ranges)


def direct_links(sim: Simulation) -> SensorLinks:
    """Typed hand-over without bytes (fastest; the default until codecs are wired)."""
    return _DirectLinks(sim)
