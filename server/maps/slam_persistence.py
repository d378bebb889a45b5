"""Submaps and pose graph saved with the map autosave, and continued after a restart.

Beside ``map.npz`` the autosave writes ``slam.npz`` (``mapping.slam_file``): every submap
and, with the ``scanmatch`` pose source, the pose graph (nodes, odometry and loop-closure
edges with their robust flag, the keyframe scans the loop search matches against). At
start-up, when the map came back, :func:`restore_slam` gives the mapper its submaps again
(instead of making the whole map a fixed base layer) and the pose source its graph. The
robot is still not localized (``server.control.localization``); the pose that localizes it
joins the restored graph (``graph_store.resume``), so later scans extend that graph and a
later loop closure moves the submaps mapped before the restart too.

Consistency: the submaps are copied on the loop in the same tick as the map (the grid is
written only there); the graph is copied on the pose thread right after, in order with
its inputs (``PoseWorker.run``), so it may be a scan newer than the submaps: on restore the
submaps take the graph's node poses (and are re-composed if those moved them). The slam
file carries the map's version and CRC-32. Each save first renames the last slam file to
``slam.prev.npz``, then writes the new one, then the map: whenever a kill lands, one of the
two slam files belongs to the map on disk, and the restore takes that one. A file that is
unreadable or belongs to another map is moved aside (``slam.npz.corrupt-<ns>``) with the
reason logged, and the map loads as the base layer as before. Nothing here raises at
start-up.
"""

from __future__ import annotations

import contextlib
import logging
import os
import time
from collections.abc import Callable
from pathlib import Path

from mapping import submap_store
from mapping.errors import MapFileError
from mapping.grid import OccupancyGrid
from mapping.mapper import Mapper
from mapping.scanmatch import graph_store
from mapping.scanmatch.graph_slam import GraphSlam
from mapping.scanmatch.source import ScanMatchSource
from mapping.slam_file import SlamState, load_slam, map_crc32, save_slam
from mapping.submaps import Submap, moved_by
from mapping.types import Pose2D
from server.control.pose_worker import PoseWorker
from server.maps.persistence import remove_orphans

log = logging.getLogger("amr.persistence")

SLAM_FILE = "slam.npz"
AHEAD = "saved with another map"


def set_aside(path: Path, why: str) -> Path:
    """Move ``path`` to ``<name>.corrupt-<ns>`` and log ``why``; returns the new path."""
    aside = path.with_name(f"{path.name}.corrupt-{time.time_ns()}")
    try:
        os.replace(path, aside)
    except OSError as exc:
        log.error("saved submaps and graph %s not used (%s) and cannot be moved aside: %s", path, why, exc)
        return path
    log.error("saved submaps and graph %s not used (%s); moved to %s, the map is the base", path, why, aside)
    return aside


def previous_path(path: Path) -> Path:
    """Where the save before the newest is kept (``slam.prev.npz`` beside ``slam.npz``)."""
    return path.with_name(f"{path.stem}.prev{path.suffix}")


def _candidate(path: Path, grid: OccupancyGrid) -> tuple[SlamState | None, str | None]:
    """(state, None) when ``path`` belongs to ``grid``; (None, why not) otherwise."""
    try:
        state = load_slam(path)
    except MapFileError as exc:
        return None, str(exc)
    if state.map_version != grid.version or state.map_crc32 != map_crc32(grid):
        return None, f"{AHEAD} (version {state.map_version}, the map's is {grid.version})"
    return state, None


def restore_slam(path: Path, mapper: Mapper | None) -> SlamState | None:
    """Give ``mapper`` (just built on the restored map) the submaps and graph saved with
    that map; returns what was restored, or None (no file, or set aside: logged).
    ``mapper`` None: no map came back, so a slam file has nothing to belong to.

    Of ``path`` and :func:`previous_path` the one saved with the map is used (a kill after
    the new slam file but before the new map leaves the previous pair on disk); a newer
    file without its map is removed, an unreadable or foreign one is set aside."""
    prev = previous_path(path)
    remove_orphans(path)
    found = [p for p in (path, prev) if p.exists()]
    if not found:
        return None
    if mapper is None:
        for p in found:
            set_aside(p, "no saved map beside it")
        return None
    grid = mapper.grid
    state: SlamState | None = None
    reasons: dict[Path, str] = {}
    for p in found:
        state, why = _candidate(p, grid)
        if state is not None:
            if p == prev and path.exists():
                why_not = reasons.get(path, "")
                if why_not.startswith(AHEAD):  # the newest slam file's map was never written
                    log.info("%s is a save ahead of the map; using %s", path, prev)
                    path.unlink(missing_ok=True)
                else:
                    set_aside(path, why_not)
                with contextlib.suppress(OSError):
                    os.replace(prev, path)
            break
        assert why is not None
        reasons[p] = why
    if state is None:
        for p, why in reasons.items():
            set_aside(p, why)
        return None
    try:
        store = submap_store.restore(state.submaps, grid.config, mapper.submaps.config)
        source = mapper.pose_source
        slam: GraphSlam | None = None
        if state.graph is not None and isinstance(source, ScanMatchSource):
            slam = graph_store.restore(state.graph, source.config, source.keep_trajectory)
    except (MapFileError, ValueError) as exc:  # another resolution; a graph the pose graph refuses
        set_aside(path, f"{type(exc).__name__}: {exc}")
        return None
    if state.graph is not None and slam is None:
        log.warning("%s holds a pose graph but the pose source has none: the submaps stay put", path)
    if slam is not None:
        assert isinstance(source, ScanMatchSource)
        source.restore_graph(slam)
        poses = slam.graph.poses_array()

        def stale(key: tuple[int, int], sub: Submap) -> bool:
            # Where the graph puts the submap's frame (its node times frame_in_node), against
            # where it was saved; beyond rounding, the graph is the newer of the two.
            if key[0] != state.generation or not 0 <= key[1] < len(poses):
                return False
            node = Pose2D(*(float(v) for v in poses[key[1]]))
            return moved_by(sub.pose, node.compose(sub.frame_in_node), sub.radius_m()) > 1e-9

        if any(stale(k, s) for k, s in store.submaps.items()):
            store.update_poses(state.generation, poses)
    mapper.restore_submaps(store, state.generation, slam)
    log.info(
        "continuing %d submaps%s",
        len(store.submaps),
        f" and a pose graph of {len(slam.graph)} nodes" if slam is not None else "",
    )
    return state


class SlamSaver:
    """The autosave's second half (``Autosaver(extra=...)``): captures submaps and graph
    for the map copy being saved and returns the writer to run off the loop.

    Args:
        path: the slam file.
        mapper: returns the live mapper.
        pose_worker: the thread the graph is stepped on.
    """

    def __init__(self, path: Path, mapper: Callable[[], Mapper], pose_worker: PoseWorker) -> None:
        self.path = path
        self._mapper = mapper
        self._pose_worker = pose_worker
        self.last_state: SlamState | None = None

    async def capture(self, grid: OccupancyGrid) -> Callable[[], None]:
        """Call on the loop in the same tick as ``grid`` was copied (before any await)."""
        mapper = self._mapper()
        submaps = submap_store.snapshot(mapper.submaps)
        generation = mapper.submap_generation
        owner = mapper.graph_owner
        graph = None
        if isinstance(owner, GraphSlam):
            slam = owner
            graph = await self._pose_worker.run(lambda: graph_store.snapshot(slam))
        path = self.path

        def write() -> None:
            if not submaps.records and graph is None:
                # Nothing to keep (no submaps yet, or a new map): no stale file beside it.
                path.unlink(missing_ok=True)
                previous_path(path).unlink(missing_ok=True)
                self.last_state = None
                return
            state = SlamState(grid.version, map_crc32(grid), generation, submaps, graph)
            # The pair on disk stays whole at every instant of a kill: the previous file
            # (still the map's) is kept until the new map replaces the old one.
            if path.exists():
                os.replace(path, previous_path(path))
            save_slam(path, state)
            self.last_state = state

        return write
