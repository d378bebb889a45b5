"""Submap figures for ``amr-console bench`` (section ``submaps``).

``submap_integrate_scans_per_s``: the real exp2.dat scans (as in the ``mapping`` section,
at their encoder dead-reckoning poses) integrated into the active submap
(``SubmapStore.integrate``: the anchor-frame transform, the growth check and the kernel),
on the grids of the ``mapping`` section; ``live_plus_submap_scans_per_s``: the per-scan work
of the ``scanmatch`` mode, the live grid and the submap both (``integrate`` with ``live``:
one ray walk updates both grids). Medians over repetitions,
wall clock, with CPU-time twins and the 1-minute load average (2 shared cores).

``recompose_*``: a 100 m x 100 m map at 0.05 m holding 5 x 5 copies of the exp2 run 20 m
apart (one submap per 64 scans), then a loop closure that moves every submap (a rotation
growing to 0.3 degrees and a shift growing to 0.4 m along the run): the time to plan on the
loop (``prepare``), compose on the worker (``run``, on ``compose.THREADS`` threads; its CPU
time counts both) and swap in on the loop (``apply``), the tiles changed and the bytes of
the MapTiles delta that streams them (zlib 6) with the time to encode it, and the same
for a closure that moves only the last tenth of the submaps. The mapper keeps its
composition buffers, so the first composition (``recompose_first_all_moved``) also pays
for their fresh pages; the medians are over further closures on the same map, each moving
the submaps again.
"""

from __future__ import annotations

import math
import os
import statistics
import time
from pathlib import Path
from typing import Any

from mapping import compose
from mapping.grid import GridConfig, OccupancyGrid
from mapping.submaps import Anchor, SubmapConfig, SubmapStore
from mapping.types import Beams, Pose2D
from server.bench.inputs import describe_log, with_inputs
from server.bench.mapping import GRIDS, exp2_path, load_exp2
from server.stream.mapstream import MapStream

BIG = GridConfig(width_cells=2000, height_cells=2000, resolution_m=0.05, max_cells=4_000_000)
COPIES = 5
SPACING_M = 20.0
SCANS_PER_SUBMAP = 64


def _rates(
    config: GridConfig, poses: list[Pose2D], beams: list[Beams], repeats: int, live: bool
) -> tuple[float, float]:
    wall: list[float] = []
    cpu: list[float] = []
    anchor = Anchor(0, 0, Pose2D(0.0, 0.0, 0.0))
    for _ in range(repeats):
        store = SubmapStore(config)
        grid = OccupancyGrid(config)
        t0, c0 = time.perf_counter(), time.thread_time()
        for pose, b in zip(poses, beams, strict=True):
            store.integrate(pose, b, anchor, grid if live else None)
        c1, t1 = time.thread_time(), time.perf_counter()
        wall.append(len(beams) / (t1 - t0))
        cpu.append(len(beams) / max(c1 - c0, 1e-9))
    return statistics.median(wall), statistics.median(cpu)


def _big_map(poses: list[Pose2D], beams: list[Beams]) -> tuple[OccupancyGrid, SubmapStore]:
    grid = OccupancyGrid(BIG)
    store = SubmapStore(BIG, SubmapConfig())
    node = 0
    for i in range(COPIES):
        for j in range(COPIES):
            shift = Pose2D(-40.0 + SPACING_M * i, -40.0 + SPACING_M * j, 0.0)
            for k, (pose, b) in enumerate(zip(poses, beams, strict=True)):
                world = shift.compose(pose)
                if k % SCANS_PER_SUBMAP == 0:
                    node += 1
                    anchor = Anchor(0, node, world)
                store.integrate(world, b, anchor, grid)  # as the mapper does: one walk
    return grid, store


def _closure(store: SubmapStore, first: int) -> None:
    """Move submaps ``first..`` by a correction that grows along the run."""
    subs = list(store.submaps.values())
    n = len(subs)
    for idx, sub in enumerate(subs[first:], start=first):
        f = (idx + 1) / n
        dth = math.radians(0.3) * f
        c, s = math.cos(dth), math.sin(dth)
        p = sub.composed_pose
        sub.pose = Pose2D(c * p.x_m - s * p.y_m + 0.4 * f, s * p.x_m + c * p.y_m - 0.2 * f, p.theta_rad + dth)


def _recompose(
    grid: OccupancyGrid, store: SubmapStore, first: int, workspace: compose.Workspace
) -> dict[str, float]:
    _closure(store, first)
    stream = MapStream(lambda: grid)
    t0 = time.perf_counter()
    job = compose.prepare(store, grid, workspace=workspace)
    t1 = time.perf_counter()
    assert job is not None
    c1 = time.process_time()  # both composing threads (nothing else runs in this process)
    result = compose.run(job, grid)
    c2 = time.process_time()
    t2 = time.perf_counter()
    tiles = compose.apply(result, grid, [])
    t3 = time.perf_counter()
    assert tiles is not None
    frame = stream.tiles_frame(tiles)
    t4 = time.perf_counter()
    return {
        "prepare_ms": (t1 - t0) * 1e3,
        "run_ms": (t2 - t1) * 1e3,
        "run_cpu_ms": (c2 - c1) * 1e3,
        "apply_ms": (t3 - t2) * 1e3,
        "total_ms": (t3 - t0) * 1e3,
        "moved_submaps": float(len(store.submaps) - first),
        "tiles": float(len(tiles)),
        "delta_bytes": float(len(frame)),
        "delta_encode_ms": (t4 - t3) * 1e3,
    }


def run(quick: bool, data_dir: Path | None = None, log: Path | None = None) -> dict[str, Any]:
    """The ``submaps`` bench section (see the module docstring)."""
    path = exp2_path(data_dir) if log is None else log
    poses, beams = load_exp2(path)
    repeats = 3 if quick else 7
    _rates(GRIDS["480x360@0.2"], poses[:10], beams[:10], 1, True)  # warm-up
    sub = {k: _rates(c, poses, beams, repeats, False) for k, c in GRIDS.items()}
    both = {k: _rates(c, poses, beams, repeats, True) for k, c in GRIDS.items()}
    compose_runs = 1 if quick else 3
    full: list[dict[str, float]] = []
    local: list[dict[str, float]] = []
    memory = 0
    # As in the server: the mapper keeps one workspace; the first composition pays its pages.
    workspace = compose.Workspace()
    grid, store = _big_map(poses, beams)
    memory = store.nbytes()
    first = _recompose(grid, store, 0, workspace)
    for _ in range(compose_runs):
        full.append(_recompose(grid, store, 0, workspace))
        local.append(_recompose(grid, store, len(store.submaps) * 9 // 10, workspace))
    n_submaps = len(store.submaps)

    def med(runs: list[dict[str, float]]) -> dict[str, float]:
        return {k: round(statistics.median(r[k] for r in runs), 1) for k in runs[0]}

    figures = {
        "submap_integrate_scans_per_s": {k: round(v[0]) for k, v in sub.items()},
        "submap_integrate_scans_per_cpu_s": {k: round(v[1]) for k, v in sub.items()},
        "live_plus_submap_scans_per_s": {k: round(v[0]) for k, v in both.items()},
        "live_plus_submap_scans_per_cpu_s": {k: round(v[1]) for k, v in both.items()},
        "recompose_first_all_moved": {k: round(v, 1) for k, v in first.items()},
        "recompose_all_moved": med(full),
        "recompose_last_tenth_moved": med(local),
        "recompose_submaps": n_submaps,
        "recompose_submap_mb": round(memory / 1e6, 1),
        "submaps_bench_load_avg_1min": round(os.getloadavg()[0], 2),
    }
    scans = describe_log(path, len(beams), data_dir=data_dir)
    return with_inputs(
        "submaps",
        figures,
        {
            "*_scans_*": f"{scans}, default preprocessing, encoder dead-reckoning poses; "
            f"grids {', '.join(GRIDS)}",
            "recompose_*": f"2000 x 2000 cells at 0.05 m, {COPIES}x{COPIES} copies of {scans} "
            f"{SPACING_M:g} m apart, a submap per {SCANS_PER_SUBMAP} scans",
            "submaps_bench_load_avg_1min": "os.getloadavg() after the runs",
        },
    )
