"""The replay pipeline as a library: a recorded log in, a map folder out.

``replay_log`` detects the log format, picks the format's config preset (overridden by a
user TOML file), streams the events into a :class:`~mapping.mapper.Mapper`, and writes
``map.pgm``, ``map.yaml``, ``map.png`` and ``trajectory.tum`` into a temporary folder
beside the output, which is renamed into place only when everything succeeded: after an
error there is no output folder and no temporary one.

Memory stays flat: events are streamed, each trajectory line is written as its scan is
integrated, and the only buffer is the short queue of scans waiting for the odometry to
pass their stamp (odometry-pose logs).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mapping.config import FORMAT_PRESETS, RobotConfig, load_robot_config, robot_config_from_dict
from mapping.errors import ReplayError
from mapping.logs import (
    CompassEvent,
    EncoderEvent,
    LogEvent,
    LogFormatError,
    OdometryEvent,
    ScanEvent,
    open_log,
)
from mapping.logs.events import ns_to_seconds_text
from mapping.mapper import Mapper
from mapping.pose import make_pose_source
from mapping.preprocess import PreprocessConfig, preprocess_scan, preprocess_urg
from mapping.trajectory import tum_line
from mapping.types import Beams, Pose2D

#: Formats whose odometry is logged as poses at their own rate (interpolated to scans).
ODOMETRY_POSE_FORMATS = frozenset({"rosbag", "carmen"})
#: Scans held back waiting for odometry; beyond this the oldest goes with the last pose.
MAX_HELD_SCANS = 64
OUTPUT_FILES = ("map.pgm", "map.yaml", "map.png", "trajectory.tum")


@dataclass(frozen=True, slots=True)
class ReplaySummary:
    """What a replay did."""

    log_format: str
    pose_source: str
    scans: int
    distance_m: float
    #: Map size in metres (width, height) and the world box of the observed cells
    #: (min_x, min_y, max_x, max_y), None when nothing was observed.
    map_size_m: tuple[float, float]
    observed_extent_m: tuple[float, float, float, float] | None
    dropped_points: int
    wall_s: float
    out_dir: Path

    @property
    def scans_per_s(self) -> float:
        return self.scans / self.wall_s if self.wall_s > 0 else math.inf

    def to_json_dict(self) -> dict[str, Any]:
        """The summary as plain JSON values."""
        return {
            "log_format": self.log_format,
            "pose_source": self.pose_source,
            "scans": self.scans,
            "distance_m": self.distance_m,
            "map_size_m": list(self.map_size_m),
            "observed_extent_m": None if self.observed_extent_m is None else list(self.observed_extent_m),
            "dropped_points": self.dropped_points,
            "wall_s": self.wall_s,
            "scans_per_s": self.scans_per_s,
            "out_dir": str(self.out_dir),
        }

    def lines(self) -> list[str]:
        """Human-readable summary lines."""
        w, h = self.map_size_m
        extent = (
            "nothing observed"
            if self.observed_extent_m is None
            else "x {0:.2f}..{2:.2f} m, y {1:.2f}..{3:.2f} m".format(*self.observed_extent_m)
        )
        return [
            f"log format:      {self.log_format} (pose source {self.pose_source})",
            f"scans:           {self.scans}",
            f"distance driven: {self.distance_m:.2f} m",
            f"map:             {w:.2f} m x {h:.2f} m; observed {extent}",
            f"dropped points:  {self.dropped_points}",
            f"time:            {self.wall_s:.2f} s ({self.scans_per_s:.0f} scans/s)",
            f"output:          {self.out_dir}",
        ]


def resolve_config(
    log_format: str, config_path: str | Path | None, log_path: str | Path | None = None
) -> RobotConfig:
    """The format's preset, with the user's TOML file (if any) merged on top.

    Without a TOML file, one of our MCAP recordings replays with the robot configuration it
    was recorded with (stored in its metadata), so the map comes from the raw data alone.
    """
    preset = FORMAT_PRESETS.get(log_format, "paper")
    if config_path is None and log_format == "mcap" and log_path is not None:
        from mapping.logs.mcap_log import read_metadata

        recorded = read_metadata(log_path).get("robot_config")
        if recorded:
            try:
                table = json.loads(recorded)
            except json.JSONDecodeError as exc:
                raise LogFormatError(f"{log_path}: damaged robot_config metadata: {exc}") from exc
            return robot_config_from_dict(table)
    if config_path is None:
        return robot_config_from_dict({}, preset=preset)
    return load_robot_config(config_path, preset=preset)


def preprocess_event(event: ScanEvent, cfg: PreprocessConfig) -> Beams:
    """Raw URG values take the paper's URG rules; other lasers the generic path."""
    if event.urg is not None:
        urg = event.urg
        return preprocess_urg(urg.ranges_mm, urg.first_step, urg.cluster, event.stamp_ns, cfg)
    return preprocess_scan(event.scan, cfg)


def ordered_for_mapping(events: Iterable[LogEvent], hold_scans: bool) -> Iterator[LogEvent]:
    """Reorder so each scan comes after the odometry pose that follows its stamp.

    With ``hold_scans`` a scan waits until an odometry pose at or after its stamp has been
    passed on (so the pose source interpolates rather than extrapolates); other events are
    never delayed. At most ``MAX_HELD_SCANS`` wait; at the end of the log all are released.
    """
    held: deque[ScanEvent] = deque()
    for event in events:
        if not hold_scans:
            yield event
            continue
        if isinstance(event, ScanEvent):
            held.append(event)
            if len(held) > MAX_HELD_SCANS:
                yield held.popleft()
            continue
        yield event
        if isinstance(event, OdometryEvent):
            while held and held[0].stamp_ns <= event.stamp_ns:
                yield held.popleft()
    yield from held


def _observed_extent(mapper: Mapper) -> tuple[float, float, float, float] | None:
    grid = mapper.grid
    known = grid.occupancy() >= 0
    rows = np.flatnonzero(known.any(axis=1))
    cols = np.flatnonzero(known.any(axis=0))
    if rows.size == 0:
        return None
    res = grid.resolution_m
    return (
        grid.origin_x_m + float(cols[0]) * res,
        grid.origin_y_m + float(rows[0]) * res,
        grid.origin_x_m + float(cols[-1] + 1) * res,
        grid.origin_y_m + float(rows[-1] + 1) * res,
    )


def _prepare_output(out_dir: Path, overwrite: bool) -> Path:
    if out_dir.exists():
        if not out_dir.is_dir():
            raise ReplayError(f"{out_dir}: exists and is not a folder")
        if any(out_dir.iterdir()) and not overwrite:
            raise ReplayError(f"{out_dir}: folder exists and is not empty (use --force to replace it)")
    parent = out_dir.resolve().parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", suffix=".tmp", dir=parent))
        # mkdtemp makes the folder private; the result is an ordinary output folder.
        umask = os.umask(0)
        os.umask(umask)
        tmp.chmod(0o777 & ~umask)
        return tmp
    except OSError as exc:
        raise ReplayError(f"{out_dir}: cannot create the output folder: {exc.strerror or exc}") from exc


def _commit_output(tmp: Path, out_dir: Path) -> None:
    if out_dir.exists():
        # Swap via a second rename so a failure never leaves neither folder behind.
        trash = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", suffix=".old", dir=tmp.parent))
        os.rename(out_dir, trash / "old")
        os.rename(tmp, out_dir)
        shutil.rmtree(trash, ignore_errors=True)
    else:
        os.rename(tmp, out_dir)


def _save_maps(mapper: Mapper, folder: Path) -> None:
    from mapping import mapfiles

    mapfiles.save_pgm_yaml(mapper.grid, folder / "map.pgm", folder / "map.yaml")
    mapfiles.save_png(mapper.grid, folder / "map.png")


def replay_log(
    log_path: str | Path,
    out_dir: str | Path,
    *,
    config: RobotConfig | None = None,
    config_path: str | Path | None = None,
    pose_source: str | None = None,
    initial_map: str | Path | None = None,
    overwrite: bool = False,
    progress: Callable[[Iterable[Any], int | None], Iterable[Any]] | None = None,
    clock: Callable[[], int] = time.monotonic_ns,
) -> ReplaySummary:
    """Replay a log into a map folder.

    Args:
        log_path: a BreezySLAM ``.dat``, ROS bag, CARMEN ``.clf`` or MCAP file.
        out_dir: the folder to create (replaced only with ``overwrite``).
        config: use this configuration instead of the format preset + ``config_path``.
        config_path: a TOML file merged over the format's preset.
        pose_source: ``odometry``, ``fused`` or ``scanmatch``; default from the config.
        initial_map: a map file (``mapping.mapfiles.load_map``) to continue mapping on, a
            partially known environment; its size, resolution and origin replace the
            config's, the log's first pose is the map's world origin.
        overwrite: replace an existing non-empty ``out_dir``.
        progress: wraps the event stream, given the expected scan count (e.g. tqdm).
        clock: ns clock for the timing in the summary.

    Raises:
        LogFormatError: the log is unreadable or malformed (no output is left).
        ConfigError: a bad configuration value (named by key).
        ReplayError: the output folder exists or cannot be created.
        MapFileError: ``initial_map`` cannot be loaded.
    """
    started = clock()
    log = open_log(log_path)
    cfg = config if config is not None else resolve_config(log.format, config_path, log_path)
    source_name = pose_source or cfg.pose_source
    source = make_pose_source(cfg, source_name)
    grid = None
    if initial_map is not None:
        from mapping import mapfiles

        grid = mapfiles.load_map(initial_map, cfg.grid)
    out = Path(out_dir)
    tmp = _prepare_output(out, overwrite)
    try:
        mapper = Mapper(cfg, grid, pose_source=source)
        events: Iterable[Any] = ordered_for_mapping(log.events(), log.format in ODOMETRY_POSE_FORMATS)
        if progress is not None:
            events = progress(events, log.scan_count())
        distance = 0.0
        last_pose: Pose2D | None = None
        with (tmp / "trajectory.tum").open("w", encoding="ascii") as tum:
            for event in events:
                if isinstance(event, ScanEvent):
                    try:
                        update = mapper.on_scan(preprocess_event(event, cfg.preprocess))
                    except ValueError as exc:
                        # Preprocessing and the grid reject impossible scans and poses.
                        stamp = ns_to_seconds_text(event.stamp_ns)
                        raise LogFormatError(f"{log.path}: scan at t = {stamp} s: {exc}") from exc
                    tum.write(tum_line(update.stamp_ns, update.pose) + "\n")
                    if last_pose is not None:
                        distance += math.hypot(
                            update.pose.x_m - last_pose.x_m, update.pose.y_m - last_pose.y_m
                        )
                    last_pose = update.pose
                elif isinstance(event, EncoderEvent):
                    mapper.on_encoders(event.sample)
                elif isinstance(event, OdometryEvent):
                    mapper.on_odometry_pose(event.sample)
                elif isinstance(event, CompassEvent):
                    mapper.on_compass(event.sample)
        optimized = getattr(source, "optimized_trajectory", None)
        if callable(optimized):
            # A pose graph re-optimised past poses: the offline trajectory shows them.
            with (tmp / "trajectory.tum").open("w", encoding="ascii") as tum:
                for stamp_ns, pose in optimized():
                    tum.write(tum_line(stamp_ns, pose) + "\n")
        # Loop closures moved the submaps: the saved map is composed at the optimised poses.
        mapper.recompose()
        _save_maps(mapper, tmp)
        extent = _observed_extent(mapper)
        _commit_output(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    grid = mapper.grid
    return ReplaySummary(
        log_format=log.format,
        pose_source=source_name,
        scans=mapper.scans,
        distance_m=distance,
        map_size_m=(grid.width * grid.resolution_m, grid.height * grid.resolution_m),
        observed_extent_m=extent,
        dropped_points=grid.dropped_points,
        wall_s=(clock() - started) * 1e-9,
        out_dir=out,
    )
