"""Map persistence: atomic autosave of the live grid and restore at start-up.

The map is saved as ``<state_dir>/map.npz`` (raw log-odds, the known mask and the geometry)
every ``autosave_period_s`` while it changes, on ``SaveMap``, and on shutdown. A save writes
a temporary file in the same folder, fsyncs it, renames it over the old file and fsyncs the
folder: a kill -9 at any instant leaves either the previous or the new complete file, and
loses at most one autosave period of mapping. A file that cannot be read at start-up is
moved aside (``map.npz.corrupt-<ns>``), never overwritten, and mapping starts fresh.

The arrays are copied on the event loop (cheap) and compressed and written on a worker
thread, so a big map never stalls the control loop.
"""

from __future__ import annotations

import asyncio
import io
import logging
import os
import time
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from mapping.grid import GridConfig, OccupancyGrid

log = logging.getLogger("amr.persistence")

FORMAT = "amr-console-grid-1"
MAP_FILE = "map.npz"


@dataclass(frozen=True, slots=True)
class GridData:
    """A copy of what is saved: enough to rebuild the grid and keep mapping on it."""

    logodds: npt.NDArray[np.float32]
    known: npt.NDArray[np.bool_]
    resolution_m: float
    origin_x_m: float
    origin_y_m: float

    @classmethod
    def of(cls, grid: OccupancyGrid) -> GridData:
        return cls(
            np.array(grid.logodds, dtype=np.float32, copy=True),
            np.array(grid.known_mask(), dtype=np.bool_, copy=True),
            float(grid.resolution_m),
            float(grid.origin_x_m),
            float(grid.origin_y_m),
        )


def _fsync_dir(folder: Path) -> None:
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def encode_npz(data: GridData) -> bytes:
    """The npz bytes of a grid copy (also served as ``/api/map.npz``)."""
    buf = io.BytesIO()
    np.savez_compressed(
        buf,
        format=np.array(FORMAT),
        logodds=data.logodds,
        known=data.known,
        resolution_m=np.float64(data.resolution_m),
        origin_x_m=np.float64(data.origin_x_m),
        origin_y_m=np.float64(data.origin_y_m),
    )
    return buf.getvalue()


def write_atomic(path: Path, payload: bytes) -> None:
    """Write ``payload`` to ``path`` so that a crash leaves the old or the new file."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{time.monotonic_ns()}.tmp")
    try:
        with open(tmp, "wb") as f:
            f.write(payload)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)


def decode_npz(payload: bytes, config: GridConfig) -> OccupancyGrid:
    """Rebuild a grid from npz bytes.

    Raises:
        ValueError: not our format, missing arrays, or inconsistent shapes/values.
    """
    try:
        with np.load(io.BytesIO(payload), allow_pickle=False) as z:
            if "format" not in z or str(z["format"]) != FORMAT:
                raise ValueError(f"not an {FORMAT} file")
            logodds, known = z["logodds"], z["known"]
            res, ox, oy = float(z["resolution_m"]), float(z["origin_x_m"]), float(z["origin_y_m"])
    except (OSError, KeyError, zipfile.BadZipFile, EOFError) as exc:
        raise ValueError(f"unreadable map file: {exc}") from exc
    if not (np.isfinite([res, ox, oy]).all() and res > 0):
        raise ValueError("bad map geometry")
    return OccupancyGrid.from_logodds(logodds, known, res, ox, oy, config)


def load_map(path: Path, config: GridConfig) -> OccupancyGrid | None:
    """The saved grid, or None when there is none or it is unreadable (then moved aside)."""
    try:
        payload = path.read_bytes()
    except FileNotFoundError:
        return None
    try:
        return decode_npz(payload, config)
    except ValueError as exc:
        aside = path.with_name(f"{path.name}.corrupt-{time.time_ns()}")
        os.replace(path, aside)
        log.error("saved map %s is unreadable (%s); moved to %s, starting a new map", path, exc, aside)
        return None


class Autosaver:
    """Saves the map every ``period_s`` while it changes, and on demand.

    Args:
        path: the map file.
        grid: returns the live grid.
        version: returns the map version (a save is skipped when unchanged).
        period_s: the autosave period.
    """

    def __init__(
        self,
        path: Path,
        grid: Callable[[], OccupancyGrid],
        version: Callable[[], int],
        period_s: float,
    ) -> None:
        self.path = path
        self._grid = grid
        self._version = version
        self._period_s = period_s
        self._saved_version: int | None = None
        self._lock = asyncio.Lock()
        self.saves = 0
        self.last_error: str | None = None

    async def save_now(self) -> bool:
        """Save if the map changed since the last save; True if a file was written."""
        async with self._lock:
            version = self._version()
            if version == self._saved_version and self.path.exists():
                return False
            data = GridData.of(self._grid())
            try:
                await asyncio.to_thread(lambda: write_atomic(self.path, encode_npz(data)))
            except OSError as exc:
                self.last_error = f"cannot save the map to {self.path}: {exc}"
                log.error("%s", self.last_error)
                return False
            self._saved_version = version
            self.saves += 1
            self.last_error = None
            return True

    async def run(self) -> None:
        """Autosave loop (cancel to stop; call :meth:`save_now` afterwards for the final save)."""
        while True:
            await asyncio.sleep(self._period_s)
            await self.save_now()
