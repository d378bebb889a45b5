"""Scan-matching figures for ``amr-console bench`` (section ``scanmatch``).

``scanmatch_ms_per_scan_682_at_0.05``: median wall time of ``ScanMatchSource.on_scan``
(matching, keyframes, loop closures and graph optimisation included) per scan of the
BreezySLAM exp2.dat log: URG-04LX, 682 beams, 0.05 m likelihood field, wheel odometry as
the prior. ``_p95``, ``_p99`` and ``_max`` show the tail (keyframes with a loop-closure
search). ``quick`` times the first 200 scans only.

Without ``quick``: the whole Freiburg Intel, FR079 and MIT CSAIL logs through the source
(no output grid), with their wall time and the Kuemmerle relations errors of the optimised
trajectory (``*_trans_err_m`` mean absolute, ``*_rot_err_deg``).

Every log comes from ``$AMR_SHARED_DATA`` (:mod:`server.bench.inputs`); a missing one is a
:class:`~server.errors.BenchError`, not a skipped figure. ``scanmatch_inputs`` names the
log and scan count behind each figure.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mapping.config import FORMAT_PRESETS, RobotConfig, robot_config_from_dict
from mapping.grid import OccupancyGrid
from mapping.logs import EncoderEvent, OdometryEvent, ScanEvent, open_log
from mapping.pose import make_pose_source
from mapping.replay import ODOMETRY_POSE_FORMATS, ordered_for_mapping, preprocess_event
from mapping.types import Pose2D
from server.bench.inputs import describe_log, shared_file, with_inputs

EXP2 = "breezyslam-mines/exp2.dat"
FREIBURG = "freiburg-slam-benchmark"


@dataclass(frozen=True, slots=True)
class SourceRun:
    """A log run through the ``scanmatch`` source: per-scan times and both trajectories."""

    scan_times_s: list[float]
    live: list[tuple[int, Pose2D]]
    optimized: list[tuple[int, Pose2D]]
    wall_s: float


def run_source(
    log_path: Path,
    max_scans: int | None = None,
    scanmatch: dict[str, Any] | None = None,
    clock: Callable[[], float] = time.perf_counter,
) -> SourceRun:
    """Stream a log through ``make_pose_source(config, "scanmatch")`` (format preset).

    The events are ordered as replay orders them (scans wait for the odometry past their
    stamp). Only the pose source runs: no output grid is integrated.
    """
    log = open_log(log_path)
    preset = FORMAT_PRESETS.get(log.format, "paper")
    cfg: RobotConfig = robot_config_from_dict({"scanmatch": scanmatch or {}}, preset=preset)
    source = make_pose_source(cfg, "scanmatch")
    grid = OccupancyGrid(cfg.grid)
    times: list[float] = []
    live: list[tuple[int, Pose2D]] = []
    started = clock()
    for event in ordered_for_mapping(log.events(), log.format in ODOMETRY_POSE_FORMATS):
        if isinstance(event, ScanEvent):
            beams = preprocess_event(event, cfg.preprocess)
            t0 = clock()
            pose, _ = source.on_scan(beams, grid, cfg.laser_mount)
            times.append(clock() - t0)
            live.append((beams.stamp_ns, pose))
            if max_scans is not None and len(live) >= max_scans:
                break
        elif isinstance(event, EncoderEvent):
            source.on_encoders(event.sample)
        elif isinstance(event, OdometryEvent):
            source.on_odometry_pose(event.sample)
    wall = clock() - started
    optimized = getattr(source, "optimized_trajectory", lambda: live)()
    return SourceRun(times, live, optimized, wall)


def run(quick: bool, data_dir: Path | None = None, log: Path | None = None) -> dict[str, Any]:
    """The section's figures (see the module docstring); ``log`` replaces exp2.dat (any
    BreezySLAM .dat log, e.g. a test fixture).

    Raises:
        BenchError: a log is missing from the shared data.
    """
    exp2 = shared_file(EXP2, data_dir) if log is None else log
    # Every input is looked up before anything runs: a missing log fails at once.
    bags = {
        name: (
            shared_file(f"{FREIBURG}/{name}.sort.bag", data_dir),
            shared_file(f"{FREIBURG}/{name}.relations", data_dir),
        )
        for name in ([] if quick else ["intel", "fr079", "mit-csail"])
    }
    out: dict[str, Any] = {}
    inputs: dict[str, str] = {}
    urg = run_source(exp2, max_scans=200 if quick else None)
    ms = sorted(1000.0 * t for t in urg.scan_times_s[1:])  # the first scan only seeds the map
    out["scanmatch_ms_per_scan_682_at_0.05"] = round(statistics.median(ms), 3)
    out["scanmatch_ms_per_scan_682_at_0.05_p95"] = round(ms[int(0.95 * (len(ms) - 1))], 3)
    out["scanmatch_ms_per_scan_682_at_0.05_p99"] = round(ms[int(0.99 * (len(ms) - 1))], 3)
    out["scanmatch_ms_per_scan_682_at_0.05_max"] = round(ms[-1], 3)
    out["scanmatch_urg_scans"] = len(ms) + 1
    inputs["scanmatch_ms_per_scan_682_at_0.05*"] = (
        describe_log(exp2, len(ms) + 1, data_dir=data_dir)
        + " (the first only seeds the map), wheel odometry prior"
    )
    inputs["scanmatch_urg_scans"] = describe_log(exp2, len(ms) + 1, data_dir=data_dir)
    if quick:
        return with_inputs("scanmatch", out, inputs)
    from mapping.evaluate import evaluate_relations, read_relations

    for name, (bag, relations) in bags.items():
        result = run_source(bag)
        metrics = evaluate_relations(result.optimized, read_relations(relations))
        out[f"scanmatch_{name}_scans"] = len(result.live)
        out[f"scanmatch_{name}_source_s"] = round(result.wall_s, 1)
        out[f"scanmatch_{name}_trans_err_m"] = round(metrics.trans_abs_mean_m, 4)
        out[f"scanmatch_{name}_trans_err_std_m"] = round(metrics.trans_abs_std_m, 4)
        out[f"scanmatch_{name}_rot_err_deg"] = round(metrics.rot_abs_mean_deg, 3)
        out[f"scanmatch_{name}_relations_matched"] = metrics.matched
        inputs[f"scanmatch_{name}_*"] = (
            describe_log(bag, len(result.live), data_dir=data_dir) + f", scored against {relations.name}"
        )
    return with_inputs("scanmatch", out, inputs)
