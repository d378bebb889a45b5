"""Re-composing the global grid from submaps at their optimised poses.

Three steps, so that the expensive one can run on a worker thread while the mapper goes on
integrating scans on its own thread:

1. :func:`prepare` (mapper thread): find the submaps that moved by more than the
   tolerance, the tile-aligned region of the global grid their old and new footprints
   cover, and take a snapshot of every submap overlapping it (finished submaps are
   immutable; the active one is copied). Cheap.
2. :func:`run` (any thread): resample those submaps into the region (``compose_kernel``)
   and find the tiles whose content differs from the live grid.
3. :func:`apply` (mapper thread): integrate the scans that arrived since step 1 into the
   composed region too, write the region into the live grid and bump its version. The
   result is the composed map plus every scan since, as if the mapper had waited.

Per cell: a cell seen by one submap keeps its log-odds exactly; where several overlap their
evidence (``l - l0``) adds up and is clamped like a single update. Outside the region the
live grid is untouched.
"""

from __future__ import annotations

import dataclasses
import math
import threading
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from mapping import compose_kernel as ck
from mapping.grid import OccupancyGrid
from mapping.grid_config import logit
from mapping.submaps import Submap, SubmapStore
from mapping.types import Beams, Pose2D

Float32Array = npt.NDArray[np.float32]
BoolArray = npt.NDArray[np.bool_]
Geometry = tuple[float, float, float, int, int]
TileKey = tuple[int, int]


@dataclass(frozen=True, slots=True)
class Piece:
    """One submap's snapshot for a composition."""

    logodds: Float32Array
    known: BoolArray
    origin_x_m: float
    origin_y_m: float
    resolution_m: float
    pose: Pose2D


class Workspace:
    """Buffers kept between compositions (one composition at a time): fresh pages cost
    more than the composing itself on a large map."""

    def __init__(self) -> None:
        self._sum = np.zeros(0, dtype=np.float32)
        # The arrays a whole-grid swap replaced: the next composition writes into them.
        self._spare: tuple[Float32Array, npt.NDArray[np.int32]] | None = None

    def output(self, rows: int, cols: int) -> tuple[Float32Array, npt.NDArray[np.int32]]:
        """Arrays for a composed region: the spare pair when it fits, else new ones."""
        spare, self._spare = self._spare, None
        if spare is not None and spare[0].shape == (rows, cols):
            return spare
        return np.empty((rows, cols), dtype=np.float32), np.empty((rows, cols), dtype=np.int32)

    def give_back(self, arrays: tuple[Float32Array, npt.NDArray[np.int32]]) -> None:
        """Keep arrays a grid gave up for the next :meth:`output`."""
        self._spare = arrays

    def scratch(self, rows: int, cols: int) -> Float32Array:
        """A ``[rows, cols]`` evidence-sum array (C-contiguous view; the kernel clears it)."""
        n = rows * cols
        if self._sum.size < n:
            self._sum = np.empty(n, dtype=np.float32)
        return self._sum[:n].reshape(rows, cols)


@dataclass(slots=True)
class ComposeJob:
    """A prepared composition of the cell region ``[row0:row1, col0:col1]`` of a grid of
    ``geometry`` (origin x, origin y, resolution, width, height)."""

    geometry: Geometry
    tile_size: int
    col0: int
    row0: int
    col1: int
    row1: int
    pieces: list[Piece]
    moved: list[tuple[Submap, Pose2D]]  # (submap, where it was composed before)
    l0: float
    lmin: float
    lmax: float
    workspace: Workspace | None = None


@dataclass(slots=True)
class ComposeResult:
    """The composed region (log-odds, stamps 0/1) and the tiles in which it differs from
    the live grid."""

    job: ComposeJob
    logodds: Float32Array
    stamps: npt.NDArray[np.int32]
    tiles: set[TileKey]

    @property
    def known(self) -> BoolArray:
        known: BoolArray = self.stamps != 0
        return known


def _geometry(grid: OccupancyGrid) -> Geometry:
    return (grid.origin_x_m, grid.origin_y_m, grid.resolution_m, grid.width, grid.height)


def _cells(grid: OccupancyGrid, box: tuple[float, float, float, float]) -> tuple[int, int, int, int]:
    x0, y0, x1, y1 = box
    res = grid.resolution_m
    return (
        math.floor((x0 - grid.origin_x_m) / res) - 1,
        math.floor((y0 - grid.origin_y_m) / res) - 1,
        math.floor((x1 - grid.origin_x_m) / res) + 2,
        math.floor((y1 - grid.origin_y_m) / res) + 2,
    )


def prepare(
    store: SubmapStore, grid: OccupancyGrid, force: bool = False, workspace: Workspace | None = None
) -> ComposeJob | None:
    """Plan a re-composition of what moved (everything with ``force``); None if nothing
    moved or what moved lies outside the grid. Marks the moved submaps as composed at their
    current pose (a job that is later discarded must be followed by a fresh ``prepare``
    with ``force``)."""
    store.dirty = False
    moved = list(store.submaps.values()) if force else store.moved()
    if not moved:
        return None
    ts = grid.tile_size
    c0, r0, c1, r1 = grid.width, grid.height, 0, 0
    for sub in moved:
        for pose in (sub.composed_pose, sub.pose):
            a, b, c, d = _cells(grid, sub.footprint(pose))
            c0, r0, c1, r1 = min(c0, a), min(r0, b), max(c1, c), max(r1, d)
    c0 = max(0, c0) // ts * ts
    r0 = max(0, r0) // ts * ts
    c1 = min(grid.width, -(-max(c1, 0) // ts) * ts)
    r1 = min(grid.height, -(-max(r1, 0) // ts) * ts)
    marked = [(sub, sub.composed_pose) for sub in moved]
    for sub in moved:
        sub.composed_pose = sub.pose
    if c1 <= c0 or r1 <= r0:
        return None
    res = grid.resolution_m
    region = (
        grid.origin_x_m + c0 * res,
        grid.origin_y_m + r0 * res,
        grid.origin_x_m + c1 * res,
        grid.origin_y_m + r1 * res,
    )
    pieces = []
    for sub in store.submaps.values():
        fx0, fy0, fx1, fy1 = sub.footprint(sub.pose)
        if fx1 < region[0] or fx0 > region[2] or fy1 < region[1] or fy0 > region[3]:
            continue
        lo, known, ox, oy = sub.arrays()
        pieces.append(Piece(lo, known, ox, oy, sub.resolution_m, sub.pose))
    cfg = grid.config
    return ComposeJob(
        _geometry(grid),
        ts,
        c0,
        r0,
        c1,
        r1,
        pieces,
        marked,
        logit(cfg.p_init),
        logit(cfg.p_clamp_min),
        logit(cfg.p_clamp_max),
        workspace,
    )


#: Threads that compose one region (interleaved bands of tile rows; the machine has 2 cores)
#: when it has at least ``THREADED_CELLS`` cells: a small region takes a millisecond, less
#: than starting a thread and handing the GIL between its per-submap calls under load.
THREADS = 2
THREADED_CELLS = 1 << 20


def _row_bounds(piece: Piece, goy: float, res: float) -> tuple[float, float]:
    """Region rows ``[row0, row1)`` (from the region's lower edge ``goy``) the piece covers."""
    h, w = piece.logodds.shape
    x0, y0 = piece.origin_x_m, piece.origin_y_m
    x1, y1 = x0 + w * piece.resolution_m, y0 + h * piece.resolution_m
    c, s = math.cos(piece.pose.theta_rad), math.sin(piece.pose.theta_rad)
    ys = [piece.pose.y_m + s * x + c * y for x in (x0, x1) for y in (y0, y1)]
    return math.floor((min(ys) - goy) / res) - 1, math.floor((max(ys) - goy) / res) + 2


def _compose(
    job: ComposeJob, live: OccupancyGrid | None, threads: int, threaded_cells: int
) -> tuple[Float32Array, npt.NDArray[np.int32], npt.NDArray[np.bool_]]:
    """The region's log-odds, stamps (0/1) and per-tile "differs from ``live``" flags."""
    rows, cols = job.row1 - job.row0, job.col1 - job.col0
    ts = job.tile_size
    acc_sum = (job.workspace or Workspace()).scratch(rows, cols)
    lo, stamps = (
        job.workspace.output(rows, cols)
        if job.workspace is not None
        else (np.empty((rows, cols), dtype=np.float32), np.empty((rows, cols), dtype=np.int32))
    )
    ox, oy, res, _, _ = job.geometry
    goy = oy + job.row0 * res
    pieces = []
    for piece in job.pieces:
        params = np.zeros(ck.N_BAND_PARAMS, dtype=np.float64)
        params[ck.G_OX] = ox + job.col0 * res
        params[ck.G_OY] = goy
        params[ck.G_RES] = res
        params[ck.L0] = job.l0
        params[ck.S_OX] = piece.origin_x_m
        params[ck.S_OY] = piece.origin_y_m
        params[ck.S_RES] = piece.resolution_m
        params[ck.S_PX] = piece.pose.x_m
        params[ck.S_PY] = piece.pose.y_m
        params[ck.S_PTH] = piece.pose.theta_rad
        params[ck.ROW0], params[ck.ROW1] = _row_bounds(piece, goy, res)
        sub_lo = np.ascontiguousarray(piece.logodds, dtype=np.float32)
        pieces.append((sub_lo, np.ascontiguousarray(piece.known, dtype=np.bool_), params))
    per_tile = np.zeros((-(-rows // ts), -(-cols // ts)), dtype=np.bool_)
    if live is not None:
        sl = (slice(job.row0, job.row1), slice(job.col0, job.col1))
        live_lo, live_stamps = live.logodds[sl], live.stamps[sl]
    else:
        live_lo, live_stamps = lo, stamps

    def bands(start: int, step: int) -> None:
        ck.clear_bands(acc_sum, stamps, ts, start, step)
        for sub_lo, sub_known, params in pieces:
            ck.accumulate_bands(acc_sum, stamps, lo, sub_lo, sub_known, params, ts, start, step)
        ck.finalize_bands(
            acc_sum,
            lo,
            stamps,
            job.l0,
            job.lmin,
            job.lmax,
            live_lo,
            live_stamps,
            live is not None,
            ts,
            start,
            step,
            per_tile,
        )

    n = max(1, min(threads, per_tile.shape[0])) if rows * cols >= threaded_cells else 1
    helpers = [threading.Thread(target=bands, args=(k, n), name="compose") for k in range(1, n)]
    for t in helpers:
        t.start()
    try:
        bands(0, n)
    finally:
        for t in helpers:
            t.join()
    return lo, stamps, per_tile


def compose_region(
    job: ComposeJob, threads: int = THREADS, threaded_cells: int = THREADED_CELLS
) -> tuple[Float32Array, npt.NDArray[np.int32]]:
    """The region's log-odds (float32) and stamps (1 observed, 0 unknown) from the pieces."""
    lo, stamps, _ = _compose(job, None, threads, threaded_cells)
    return lo, stamps


def run(
    job: ComposeJob, live: OccupancyGrid, threads: int = THREADS, threaded_cells: int = THREADED_CELLS
) -> ComposeResult:
    """Compose the job's region (on ``threads`` threads if it has ``threaded_cells`` cells
    or more; the kernels release the GIL) and compare it with ``live`` (which may be
    written while this runs: a torn read only affects tiles the scans since ``prepare``
    touch, and :func:`apply` reports those anyway)."""
    lo, stamps, per_tile = _compose(job, live, threads, threaded_cells)
    tr, tc = np.nonzero(per_tile)
    t0c, t0r = job.col0 // job.tile_size, job.row0 // job.tile_size
    tiles = {(int(c) + t0c, int(r) + t0r) for r, c in zip(tr, tc, strict=True)}
    return ComposeResult(job, lo, stamps, tiles)


def apply(
    result: ComposeResult, grid: OccupancyGrid, since: Iterable[tuple[Pose2D, Beams]]
) -> set[TileKey] | None:
    """Write the composed region into ``grid`` after integrating into it the scans
    ``since`` the job was prepared (laser pose in the world, beams); returns the changed
    tiles, or None (nothing written) when the grid's geometry changed since ``prepare``.
    The result's arrays are handed over to the grid (do not apply it twice)."""
    job = result.job
    if _geometry(grid) != job.geometry:
        return None
    ox, oy, res, _, _ = job.geometry
    tiles = set(result.tiles)
    pending = list(since)
    if pending:
        region = OccupancyGrid.wrap(
            result.logodds,
            result.stamps,
            res,
            ox + job.col0 * res,
            oy + job.row0 * res,
            dataclasses.replace(grid.config, growth="fixed"),
        )
        t0c, t0r = job.col0 // job.tile_size, job.row0 // job.tile_size
        for pose, beams in pending:
            change = region.integrate(pose, beams)
            tiles.update((tc + t0c, tr + t0r) for tc, tr in change.tiles)
    replaced = grid.write_region(job.col0, job.row0, result.logodds, result.stamps, normalised=not pending)
    if replaced is not None and job.workspace is not None:
        job.workspace.give_back(replaced)
    return tiles
