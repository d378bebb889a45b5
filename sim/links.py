"""How sensor samples travel from a ``Simulation`` to the mapper in headless runs.

``direct_links`` hands over typed values (the laser reply cut and clustered as the URG
does it, encoder counts wrapped to unsigned 32 bits as the PLC registers hold them).
``sim.byte_links`` (when the drivers' codecs are present) pushes the same samples through
the device emulators' bytes and the drivers' parsers instead.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

from mapping.types import CompassSample, EncoderSample
from sim.sensors import URG_FIRST_VALID, URG_LAST_VALID
from sim.simulation import Simulation

#: The paper's laser request: steps 44..725 grouped by 3 (228 points).
SCAN_FIRST_STEP = URG_FIRST_VALID
SCAN_LAST_STEP = URG_LAST_VALID
SCAN_CLUSTER = 3


@dataclass(frozen=True, slots=True)
class SimScan:
    """A laser reply with the fields of ``drivers.laser_driver.LaserScanMsg``."""

    host_stamp_ns: int
    device_stamp_ms: int
    first_step: int
    last_step: int
    cluster: int
    ranges_mm: npt.NDArray[np.uint32]


class SensorLinks(Protocol):
    """One call per sampling instant; ``now_ns`` is the simulation time."""

    def encoders(self, now_ns: int) -> EncoderSample: ...

    def compass(self, now_ns: int) -> list[CompassSample]: ...

    def scan(self, now_ns: int) -> SimScan | None: ...


def cluster_min(values: npt.NDArray[np.uint32], cluster: int) -> npt.NDArray[np.uint32]:
    """Group ``cluster`` adjacent steps: the minimum excluding error codes (< 20), or the
    group's first code when every value is an error (URG behaviour, protocols.md 1.4)."""
    if cluster <= 1:
        return values.copy()
    n = len(values) // cluster
    groups = values[: n * cluster].reshape(n, cluster).astype(np.int64)
    valid = groups >= 20
    best = np.where(valid, groups, np.iinfo(np.int64).max).min(axis=1)
    out = np.where(valid.any(axis=1), best, groups[:, 0])
    result: npt.NDArray[np.uint32] = out.astype(np.uint32)
    return result


def wrap_uint32(count: int) -> int:
    """A counter as the PLC's 32-bit register pair holds it (``PlcTelemetry`` counts)."""
    return count % 2**32


class _DirectLinks:
    def __init__(self, sim: Simulation) -> None:
        self.sim = sim

    def encoders(self, now_ns: int) -> EncoderSample:
        left, right = self.sim.encoder_counts()
        return EncoderSample(now_ns, wrap_uint32(left), wrap_uint32(right))

    def compass(self, now_ns: int) -> list[CompassSample]:
        return [CompassSample(now_ns, *self.sim.compass_reading())]

    def scan(self, now_ns: int) -> SimScan | None:
        full = self.sim.laser_ranges_mm()
        ranges = cluster_min(full[SCAN_FIRST_STEP : SCAN_LAST_STEP + 1], SCAN_CLUSTER)
        device_ms = (now_ns // 1_000_000) % (1 << 24)
        return SimScan(now_ns, device_ms, SCAN_FIRST_STEP, SCAN_LAST_STEP, SCAN_CLUSTER, ranges)


def direct_links(sim: Simulation) -> SensorLinks:
    """Typed hand-over without bytes (fastest; the default until codecs are wired)."""
    return _DirectLinks(sim)
