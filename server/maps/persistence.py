"""Map persistence: atomic autosave of the live grid and restore at start-up.

The map is saved as ``<state_dir>/map.npz`` with ``mapping.mapfiles.save_npz`` (raw
log-odds, the known mask, geometry and grid config) every ``autosave_period_s`` while it
changes, on ``SaveMap``, and on shutdown. ``save_npz`` writes a temporary file in the same
folder, fsyncs it and renames it over the old one: a kill -9 at any instant leaves either the
previous or the new complete file, and loses at most one autosave period of mapping. A file
that cannot be read at start-up is moved aside (``map.npz.corrupt-<ns>``), never
overwritten, and mapping starts fresh.

The robot's pose at each save goes beside it, in ``<state_dir>/pose.json`` (the same atomic
write; not written while the robot is not localized): after a restart it is the first guess
of the localization (``server.control.localization``).

The grid is copied on the event loop (cheap) and compressed and written on a worker
thread, so a big map never stalls the control loop.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import os
import tempfile
import time
from collections.abc import Awaitable, Callable
from pathlib import Path

from mapping.grid import GridConfig, OccupancyGrid
from mapping.mapfiles import MapFileError, atomic_write_bytes, load_npz, save_npz
from mapping.types import Pose2D

log = logging.getLogger("amr.persistence")

MAP_FILE = "map.npz"
POSE_FILE = "pose.json"


def save_pose(path: Path, pose: Pose2D) -> None:
    """Atomically write ``{"x_m", "y_m", "heading_rad"}`` to ``path``."""
    data = {"x_m": pose.x_m, "y_m": pose.y_m, "heading_rad": pose.theta_rad}
    atomic_write_bytes(path, json.dumps(data).encode())


def load_pose(path: Path) -> Pose2D | None:
    """The pose saved with the map, or None when there is none or it is unreadable (logged)."""
    try:
        data = json.loads(path.read_text())
        pose = Pose2D(float(data["x_m"]), float(data["y_m"]), float(data["heading_rad"]))
    except FileNotFoundError:
        return None
    except (OSError, ValueError, TypeError, KeyError) as exc:
        log.warning("saved pose %s is unreadable (%s); no first guess", path, exc)
        return None
    if not all(math.isfinite(v) for v in (pose.x_m, pose.y_m, pose.theta_rad)):
        log.warning("saved pose %s is not finite; no first guess", path)
        return None
    return pose


def npz_bytes(grid: OccupancyGrid) -> bytes:
    """The ``save_npz`` bytes of a grid (for the ``/api/map.npz`` download)."""
    with tempfile.TemporaryDirectory(prefix="amr-npz-") as d:
        path = Path(d) / MAP_FILE
        save_npz(grid, path)
        return path.read_bytes()


def remove_orphans(path: Path) -> list[Path]:
    """Delete the temporary files a kill during a save of ``path`` left behind
    (``.<name>.<random>.tmp``, see ``mapping.mapfiles.atomic_write``); returns them."""
    removed = []
    for tmp in path.parent.glob(f".{path.name}.*.tmp"):
        try:
            tmp.unlink()
        except OSError as exc:
            log.warning("cannot remove the orphan %s: %s", tmp, exc)
            continue
        removed.append(tmp)
    if removed:
        log.info("removed %d orphan temporary file(s) of %s", len(removed), path.name)
    return removed


def load_map(path: Path, config: GridConfig) -> OccupancyGrid | None:
    """The saved grid, or None when there is none or it is unreadable (then moved aside).

    Orphan temporary files of an interrupted save are removed first."""
    remove_orphans(path)
    if not path.exists():
        return None
    try:
        return load_npz(path, config)
    except MapFileError as exc:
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
        pose: returns the pose to save beside the map (``POSE_FILE`` in the same folder),
            or None to leave the saved one (not localized).
        extra: called on the loop with the map copy (in the same tick it was made): returns
            a writer run on the worker thread before the map is written (the submaps and
            graph, ``server.maps.slam_persistence``).
    """

    def __init__(
        self,
        path: Path,
        grid: Callable[[], OccupancyGrid],
        version: Callable[[], int],
        period_s: float,
        pose: Callable[[], Pose2D | None] | None = None,
        extra: Callable[[OccupancyGrid], Awaitable[Callable[[], None]]] | None = None,
    ) -> None:
        self.path = path
        self._extra = extra
        self._pose = pose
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
            grid = self._grid().copy()
            pose = self._pose() if self._pose is not None else None
            if self._extra is not None:
                try:
                    await asyncio.to_thread(await self._extra(grid))
                except Exception:  # the map is still saved; its submaps load as base then
                    log.exception("cannot save the submaps and graph beside %s", self.path)
            try:
                await asyncio.to_thread(save_npz, grid, self.path)
                if pose is not None:
                    await asyncio.to_thread(save_pose, self.path.with_name(POSE_FILE), pose)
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
