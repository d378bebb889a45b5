"""Sharp GP2Y0A02YK(0F) infrared ranger: A/D counts -> volts -> distance, and back.

The curve is the datasheet's typical output (white target, 90 % reflectance) as tabulated in
protocols.md section 4, interpolated linearly between points. The measuring range is
20..150 cm; outside it a reading is flagged (``too_near``/``too_far``) and carries no
distance: below 20 cm the output falls again, so a voltage cannot be trusted there, and
beyond 150 cm the curve flattens into noise. Nothing is silently clamped.
"""

from __future__ import annotations

import math
from bisect import bisect_left
from dataclasses import dataclass
from typing import Literal

#: (distance m, typical output volts), 20..150 cm, volts strictly decreasing.
GP2Y0A02_CURVE: tuple[tuple[float, float], ...] = (
    (0.20, 2.51),
    (0.30, 1.99),
    (0.40, 1.52),
    (0.50, 1.25),
    (0.60, 1.04),
    (0.70, 0.87),
    (0.80, 0.79),
    (0.90, 0.74),
    (1.00, 0.69),
    (1.10, 0.60),
    (1.20, 0.55),
    (1.30, 0.50),
    (1.40, 0.47),
    (1.50, 0.45),
)
MIN_DISTANCE_M = GP2Y0A02_CURVE[0][0]
MAX_DISTANCE_M = GP2Y0A02_CURVE[-1][0]
#: Below the range the output peaks at 15 cm and falls again nearer (datasheet curve).
PEAK_DISTANCE_M = 0.15
PEAK_VOLTS = 2.75

IrStatus = Literal["in_range", "too_near", "too_far"]


@dataclass(frozen=True, slots=True)
class IrReading:
    """One infrared reading: distance only when ``status == "in_range"``."""

    distance_m: float | None
    volts: float
    status: IrStatus


@dataclass(frozen=True, slots=True)
class AdcConfig:
    """The PLC's A/D converter: ``volts = counts * vref_v / (2**bits - 1)``."""

    bits: int = 10
    vref_v: float = 5.0

    def __post_init__(self) -> None:
        if not 1 <= self.bits <= 24:
            raise ValueError(f"ADC bits must be 1..24, got {self.bits}")
        if not (math.isfinite(self.vref_v) and self.vref_v > 0):
            raise ValueError(f"ADC vref_v must be positive, got {self.vref_v}")

    @property
    def full_scale(self) -> int:
        """Largest count."""
        return (1 << self.bits) - 1

    def counts_to_volts(self, counts: int) -> float:
        """Convert counts; raises ValueError outside 0..full scale (a corrupt register)."""
        if not 0 <= counts <= self.full_scale:
            raise ValueError(f"A/D count {counts} outside 0..{self.full_scale} for {self.bits} bits")
        return counts * self.vref_v / self.full_scale

    def volts_to_counts(self, volts: float) -> int:
        """Nearest count for a voltage, limited to the converter's range (what hardware does)."""
        return max(0, min(self.full_scale, round(volts * self.full_scale / self.vref_v)))


_VOLTS_ASC = tuple(v for _, v in reversed(GP2Y0A02_CURVE))
_DIST_BY_VOLTS = tuple(d for d, _ in reversed(GP2Y0A02_CURVE))
_DISTS = tuple(d for d, _ in GP2Y0A02_CURVE)
_VOLTS = tuple(v for _, v in GP2Y0A02_CURVE)


def _interp(x: float, xs: tuple[float, ...], ys: tuple[float, ...]) -> float:
    i = bisect_left(xs, x)
    if i == 0:
        return ys[0]
    if i >= len(xs):
        return ys[-1]
    x0, x1, y0, y1 = xs[i - 1], xs[i], ys[i - 1], ys[i]
    return y0 + (y1 - y0) * (x - x0) / (x1 - x0)


def volts_to_reading(volts: float) -> IrReading:
    """Distance from an output voltage, flagged outside 20..150 cm."""
    if not math.isfinite(volts):
        raise ValueError(f"infrared voltage {volts} is not finite")
    if volts > _VOLTS[0]:
        return IrReading(None, volts, "too_near")
    if volts < _VOLTS[-1]:
        return IrReading(None, volts, "too_far")
    return IrReading(_interp(volts, _VOLTS_ASC, _DIST_BY_VOLTS), volts, "in_range")


def counts_to_reading(counts: int, adc: AdcConfig) -> IrReading:
    """Distance from raw A/D counts."""
    return volts_to_reading(adc.counts_to_volts(counts))


def distance_to_volts(distance_m: float) -> float:
    """Typical output voltage at ``distance_m`` (for the simulator).

    Inside 20..150 cm this inverts :func:`volts_to_reading`. Beyond 150 cm the output keeps
    falling slowly below the 150 cm level (flagged ``too_far``). Between 15 and 20 cm it
    rises to the curve's peak (2.75 V at 15 cm, flagged ``too_near``); nearer still it falls
    linearly to 0 V at contact, as the datasheet's curve does, so a very near target reads
    like a farther one: the real sensor's ambiguity, which the simulator should reproduce.
    """
    if not math.isfinite(distance_m) or distance_m < 0:
        raise ValueError(f"distance {distance_m} m must be finite and >= 0")
    if distance_m < PEAK_DISTANCE_M:
        return PEAK_VOLTS * distance_m / PEAK_DISTANCE_M
    if distance_m < MIN_DISTANCE_M:
        t = (distance_m - PEAK_DISTANCE_M) / (MIN_DISTANCE_M - PEAK_DISTANCE_M)
        return PEAK_VOLTS + (_VOLTS[0] - PEAK_VOLTS) * t
    if distance_m > MAX_DISTANCE_M:
        return max(0.0, _VOLTS[-1] - 0.1 * (distance_m - MAX_DISTANCE_M))
    return _interp(distance_m, _DISTS, _VOLTS)
