"""Typed events that every log reader yields, in time order.

A reader turns a recorded log into a stream of these frozen dataclasses; the replay
pipeline feeds them to the :class:`mapping.mapper.Mapper`. Scans keep the device-native
form when there is one (``UrgScan`` for Hokuyo URG logs) so the paper's preprocessing
rules run on raw millimetre values; every scan also carries the generic ``RangeScan``.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from mapping.types import CompassSample, EncoderSample, OdometryPoseSample, RangeScan

#: URG-04LX: steps per revolution and the front step (SCIP 2.0 specification).
URG_STEPS_PER_REV = 1024
URG_FRONT_STEP = 384


@dataclass(frozen=True, slots=True)
class UrgScan:
    """A raw URG reply: ranges in mm (values below 20 are error codes) from ``first_step``."""

    ranges_mm: npt.NDArray[np.uint32]
    first_step: int
    cluster: int


@dataclass(frozen=True, slots=True)
class ScanEvent:
    """One laser scan; ``urg`` is set when the log holds raw URG-04LX values."""

    scan: RangeScan
    urg: UrgScan | None = None

    @property
    def stamp_ns(self) -> int:
        return self.scan.stamp_ns


@dataclass(frozen=True, slots=True)
class EncoderEvent:
    """Cumulative wheel encoder counts."""

    sample: EncoderSample

    @property
    def stamp_ns(self) -> int:
        return self.sample.stamp_ns


@dataclass(frozen=True, slots=True)
class OdometryEvent:
    """An already-integrated odometry pose (ROS ``nav_msgs/Odometry``, CARMEN ODOM)."""

    sample: OdometryPoseSample

    @property
    def stamp_ns(self) -> int:
        return self.sample.stamp_ns


@dataclass(frozen=True, slots=True)
class CompassEvent:
    """A compass/AHRS attitude reading."""

    sample: CompassSample

    @property
    def stamp_ns(self) -> int:
        return self.sample.stamp_ns


LogEvent = ScanEvent | EncoderEvent | OdometryEvent | CompassEvent


@functools.lru_cache(maxsize=16)
def _urg_angles(first_step: int, cluster: int, n: int) -> npt.NDArray[np.float64]:
    step_rad = 2.0 * math.pi / URG_STEPS_PER_REV
    # A cluster of c steps is reported at the centre of its group.
    centre = first_step + (cluster - 1) / 2.0 + cluster * np.arange(n, dtype=np.float64)
    angles = (centre - URG_FRONT_STEP) * step_rad
    angles.flags.writeable = False  # shared by every scan of this geometry
    return angles


def urg_range_scan(
    ranges_mm: npt.NDArray[np.uint32], first_step: int, cluster: int, stamp_ns: int
) -> ScanEvent:
    """Wrap raw URG values as a scan event (generic ``RangeScan`` plus the raw ``UrgScan``)."""
    angles = _urg_angles(first_step, cluster, len(ranges_mm))
    valid = ranges_mm >= 20
    ranges_m = np.where(valid, ranges_mm.astype(np.float64) * 1e-3, 0.0)
    scan = RangeScan(stamp_ns, angles, ranges_m, valid, 5.6)
    return ScanEvent(scan, UrgScan(ranges_mm, first_step, cluster))


def seconds_text_to_ns(text: str) -> int:
    """Parse a decimal seconds string exactly to integer ns (``"976052905.167303"``).

    Raises:
        ValueError: not a plain decimal number.
    """
    sign = 1
    body = text.strip()
    if body.startswith(("-", "+")):
        sign = -1 if body[0] == "-" else 1
        body = body[1:]
    whole, _, frac = body.partition(".")
    if not whole and not frac:
        raise ValueError(f"not a number: {text!r}")
    if not (whole or "0").isdigit() or (frac and not frac.isdigit()):
        # Exponent notation and the like: fall back to float (loses sub-us precision).
        value = float(text)
        if not math.isfinite(value):
            raise ValueError(f"not a finite number: {text!r}")
        return round(value * 1e9)
    frac_ns = int((frac + "000000000")[:9]) if frac else 0
    if len(frac) > 9 and int(frac[9]) >= 5:
        frac_ns += 1
    return sign * (int(whole or "0") * 1_000_000_000 + frac_ns)


def ns_to_seconds_text(stamp_ns: int) -> str:
    """Format integer ns as exact decimal seconds (``976052905.167303000``)."""
    sign = "-" if stamp_ns < 0 else ""
    whole, frac = divmod(abs(stamp_ns), 1_000_000_000)
    return f"{sign}{whole}.{frac:09d}"
