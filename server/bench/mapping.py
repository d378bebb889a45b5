"""Mapping throughput for ``amr-console bench`` (section ``mapping``).

``integrate_scans_per_s``: ``OccupancyGrid.integrate`` on the real exp2.dat scans
(BreezySLAM "Mines" log, URG-04LX, 682 steps, read by ``mapping.logs.breezyslam``, default
preprocessing) at the poses encoder dead reckoning gives them. ``worst_case_scans_per_s``:
682 beams, all hits at 5.6 m, at the same poses. Each figure is the median over repetitions
of a full pass over the scans, each on a fresh grid; the time covers ``integrate`` only (the
Python call included), not parsing or preprocessing. exp2.dat is read from
``$AMR_SHARED_DATA`` (:mod:`server.bench.inputs`); without it the section cannot run
(:class:`~server.errors.BenchError`). ``mapping_inputs`` names the log and its scan count.

On a machine shared with other work the wall-clock figures drop with the load; the
``*_per_cpu_s`` twins time the same runs by this thread's CPU time, and the 1-minute load
average is reported beside them.
"""

from __future__ import annotations

import math
import os
import statistics
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from mapping.frames import LaserMount, sensor_pose
from mapping.grid import GridConfig, OccupancyGrid
from mapping.logs.breezyslam import read_breezyslam
from mapping.preprocess import PreprocessConfig, preprocess_urg
from mapping.types import Beams, Pose2D
from server.bench.inputs import describe_log, shared_file, with_inputs

GRIDS = {
    "480x360@0.2": GridConfig(width_cells=480, height_cells=360, resolution_m=0.2),
    "1920x1440@0.05": GridConfig(width_cells=1920, height_cells=1440, resolution_m=0.05),
}

#: The Mines robot (BreezySLAM examples): wheel radius, half axle, ticks/rev, laser offset.
WHEEL_RADIUS_M = 0.077
HALF_AXLE_M = 0.165
TICKS_PER_REV = 2000
LASER_AHEAD_M = 0.145
FIRST_STEP = 44
N_RANGES = 682

EXP2 = "breezyslam-mines/exp2.dat"


def exp2_path(data_dir: Path | None = None) -> Path:
    """exp2.dat in ``data_dir`` (default ``$AMR_SHARED_DATA`` or ../shared/data).

    Raises:
        BenchError: it is not there.
    """
    return shared_file(EXP2, data_dir)


def _records(path: Path) -> Iterator[tuple[int, int, int, npt.NDArray[np.float64]]]:
    """(stamp_ns, left, right, ranges_mm) per line, through the log reader."""
    for rec in read_breezyslam(path):
        yield rec.stamp_ns, rec.left_count, rec.right_count, rec.ranges_mm.astype(np.float64)


def load_exp2(path: Path) -> tuple[list[Pose2D], list[Beams]]:
    """Laser poses (encoder dead reckoning) and preprocessed beams of every scan in ``path``."""
    per_tick = 2.0 * math.pi * WHEEL_RADIUS_M / TICKS_PER_REV
    mount = LaserMount(LASER_AHEAD_M, 0.0, 0.0)
    cfg = PreprocessConfig()
    x = y = th = 0.0
    prev: tuple[int, int] | None = None
    poses: list[Pose2D] = []
    beams: list[Beams] = []
    for stamp_ns, left, right, ranges in _records(path):
        if prev is not None:
            dl, dr = (left - prev[0]) * per_tick, (right - prev[1]) * per_tick
            ds, dth = 0.5 * (dl + dr), (dr - dl) / (2.0 * HALF_AXLE_M)
            x += ds * math.cos(th + 0.5 * dth)
            y += ds * math.sin(th + 0.5 * dth)
            th += dth
        prev = (left, right)
        poses.append(sensor_pose(Pose2D(x, y, th), mount))
        beams.append(preprocess_urg(ranges, FIRST_STEP, 1, stamp_ns, cfg))
    if not beams:
        raise ValueError(f"{path}: no scans")
    return poses, beams


def _worst_case(beams: list[Beams]) -> list[Beams]:
    angles = beams[0].angles_rad if beams[0].angles_rad.shape[0] == N_RANGES else None
    if angles is None:
        from mapping.preprocess import urg_steps_to_angles

        angles = urg_steps_to_angles(FIRST_STEP, FIRST_STEP + N_RANGES - 1, 1)
    full = Beams(0, angles, np.full(N_RANGES, 5.6), np.ones(N_RANGES, dtype=np.bool_))
    return [full] * len(beams)


def scans_per_s(
    config: GridConfig, poses: list[Pose2D], beams: list[Beams], repeats: int
) -> tuple[float, float]:
    """Median scans/s of integrating ``beams`` at ``poses`` on fresh grids: by wall clock,
    and by this thread's CPU time (which other processes on a shared machine do not skew)."""
    wall: list[float] = []
    cpu: list[float] = []
    for _ in range(repeats):
        grid = OccupancyGrid(config)
        integrate = grid.integrate
        t0, c0 = time.perf_counter(), time.thread_time()
        for pose, b in zip(poses, beams, strict=True):
            integrate(pose, b)
        c1, t1 = time.thread_time(), time.perf_counter()
        wall.append(len(beams) / (t1 - t0))
        cpu.append(len(beams) / max(c1 - c0, 1e-9))
    return statistics.median(wall), statistics.median(cpu)


def run(quick: bool, data_dir: Path | None = None, log: Path | None = None) -> dict[str, Any]:
    """The ``mapping`` bench section (see the module docstring); ``log`` replaces exp2.dat
    (any BreezySLAM .dat with 682-step scans, e.g. a test fixture)."""
    path = exp2_path(data_dir) if log is None else log
    poses, beams = load_exp2(path)
    worst = _worst_case(beams)
    repeats = 3 if quick else 9
    # One untimed pass so page faults of the first grid and the first dispatch do not count.
    scans_per_s(GRIDS["480x360@0.2"], poses[:10], beams[:10], 1)
    real = {k: scans_per_s(c, poses, beams, repeats) for k, c in GRIDS.items()}
    full = {k: scans_per_s(c, poses, worst, repeats) for k, c in GRIDS.items()}
    scans = describe_log(path, len(beams), data_dir=data_dir)
    figures = {
        "integrate_scans_per_s": {k: round(v[0]) for k, v in real.items()},
        "worst_case_scans_per_s": {k: round(v[0]) for k, v in full.items()},
        # The same runs timed by CPU time, and the load they ran under (2 cores, shared).
        "integrate_scans_per_cpu_s": {k: round(v[1]) for k, v in real.items()},
        "worst_case_scans_per_cpu_s": {k: round(v[1]) for k, v in full.items()},
        "mapping_bench_load_avg_1min": round(os.getloadavg()[0], 2),
    }
    return with_inputs(
        "mapping",
        figures,
        {
            "integrate_scans_*": f"{scans}, default preprocessing, encoder dead-reckoning poses; "
            f"grids {', '.join(GRIDS)} (cells@m)",
            "worst_case_scans_*": f"{N_RANGES} hits at 5.6 m per scan at the poses of {scans}; "
            f"grids {', '.join(GRIDS)}",
            "mapping_bench_load_avg_1min": "os.getloadavg() after the runs",
        },
    )
