"""Range sources for the laser emulator: the :class:`ScanSource` Protocol, a fixed box
scene and a replay of a BreezySLAM/Mines ``.dat`` log (URG-04LX scans).

A source returns all 769 step values (index = step, 0..768) in millimetres for a given
instant; values below 20 are URG-04LX error codes (0 = no echo).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Protocol

import numpy as np
import numpy.typing as npt

from drivers.laser.messages import AFRT, AMAX, AMIN, ARES, MAX_STEP

STEPS = MAX_STEP + 1
DMAX_MM = 5600
#: Mines logs hold 682 values per scan, steps AMIN..AMAX.
_LOG_VALUES = AMAX - AMIN + 1
_LOG_FIRST_TOKEN = 24


class ScanSource(Protocol):
    """Where the emulated laser's ranges come from."""

    def ranges_mm(self, now_ns: int) -> npt.NDArray[np.uint32]:
        """All 769 step values (mm; < 20 = error code) at clock time ``now_ns``."""
        ...


def step_angles_rad() -> npt.NDArray[np.float64]:
    """Beam angle of every step, 0 = straight ahead, positive to the left (CCW)."""
    return (np.arange(STEPS, dtype=np.float64) - AFRT) * (2.0 * math.pi / ARES)


class BoxScene:
    """A sensor at ``(x_m, y_m)`` inside an axis-aligned rectangular room, facing +x.

    Steps outside the detection range 44..725 and walls beyond 5.6 m read error code 0.
    """

    def __init__(
        self, width_m: float = 6.0, depth_m: float = 4.0, x_m: float = 2.0, y_m: float = 1.5
    ) -> None:
        if not (0 < x_m < width_m and 0 < y_m < depth_m):
            raise ValueError("the sensor must be inside the box")
        a = step_angles_rad()
        c, s = np.cos(a), np.sin(a)
        with np.errstate(divide="ignore", invalid="ignore"):
            tx = np.where(c > 1e-12, (width_m - x_m) / c, np.where(c < -1e-12, -x_m / c, np.inf))
            ty = np.where(s > 1e-12, (depth_m - y_m) / s, np.where(s < -1e-12, -y_m / s, np.inf))
        mm = np.rint(np.minimum(tx, ty) * 1000.0)
        mm[(mm > DMAX_MM) | ~np.isfinite(mm)] = 0
        mm[:AMIN] = 0
        mm[AMAX + 1 :] = 0
        self._ranges = mm.astype(np.uint32)

    def ranges_mm(self, now_ns: int) -> npt.NDArray[np.uint32]:
        return self._ranges


def read_mines_log(path: str | Path) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.uint32]]:
    """Read a Mines ``.dat`` log: (timestamps in µs, ranges [scans, 769] by step).

    Raises:
        ValueError: a line does not hold 682 ranges after its 24 leading tokens.
    """
    stamps: list[int] = []
    scans: list[npt.NDArray[np.uint32]] = []
    with Path(path).open("r", encoding="ascii") as f:
        for lineno, line in enumerate(f, 1):
            toks = line.split()
            if not toks:
                continue
            if len(toks) < _LOG_FIRST_TOKEN + _LOG_VALUES:
                raise ValueError(
                    f"{path}:{lineno}: {len(toks)} tokens, need {_LOG_FIRST_TOKEN + _LOG_VALUES}"
                )
            try:
                stamps.append(int(toks[0]))
                values = np.array(toks[_LOG_FIRST_TOKEN : _LOG_FIRST_TOKEN + _LOG_VALUES], dtype=np.int64)
            except ValueError as exc:
                raise ValueError(f"{path}:{lineno}: non-integer field") from exc
            full = np.zeros(STEPS, dtype=np.uint32)
            full[AMIN : AMAX + 1] = np.clip(values, 0, (1 << 18) - 1)
            scans.append(full)
    if not scans:
        raise ValueError(f"{path}: no scans")
    return np.array(stamps, dtype=np.int64), np.stack(scans)


class LogReplay:
    """Replays a Mines log at its recorded pace, looping; time starts at the first call."""

    def __init__(self, path: str | Path, loop: bool = True) -> None:
        stamps_us, self._scans = read_mines_log(path)
        self._offsets_ns = (stamps_us - stamps_us[0]) * 1000
        span = int(self._offsets_ns[-1])
        self._period_ns = span + (span // max(len(stamps_us) - 1, 1) if len(stamps_us) > 1 else 100_000_000)
        self._loop = loop
        self._start_ns: int | None = None

    def __len__(self) -> int:
        return int(self._scans.shape[0])

    def ranges_mm(self, now_ns: int) -> npt.NDArray[np.uint32]:
        if self._start_ns is None:
            self._start_ns = now_ns
        t = now_ns - self._start_ns
        if self._loop:
            t %= self._period_ns
        i = int(np.searchsorted(self._offsets_ns, t, side="right")) - 1
        scan: npt.NDArray[np.uint32] = self._scans[min(max(i, 0), len(self) - 1)]
        return scan
