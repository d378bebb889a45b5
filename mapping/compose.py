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
    """Accumulator buffers kept between compositions (one composition at a time): fresh
    pages cost more than the composing itself on a large map."""

    def __init__(self) -> None:
        self._sum = np.zeros(0, dtype=np.float32)
        self._count = np.zeros(0, dtype=np.int32)
        self._first = np.zeros(0, dtype=np.float32)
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

    def take(self, rows: int, cols: int) -> tuple[Float32Array, npt.NDArray[np.int32], Float32Array]:
        """Zeroed ``[rows, cols]`` sum, count and first-value arrays (C-contiguous views)."""
        n = rows * cols
        if self._sum.size < n:
            self._sum = np.zeros(n, dtype=np.float32)
            self._count = np.zeros(n, dtype=np.int32)
            self._first = np.zeros(n, dtype=np.float32)
        out = []
        for buf in (self._sum, self._count, self._first):
            view = buf[:n]
            view.fill(0)
            out.append(view.reshape(rows, cols))
        return out[0], out[1], out[2]  # type: ignore[return-value]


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


def compose_region(job: ComposeJob) -> tuple[Float32Array, npt.NDArray[np.int32]]:
    """The region's log-odds (float32) and stamps (1 observed, 0 unknown) from the pieces."""
    rows, cols = job.row1 - job.row0, job.col1 - job.col0
    acc_sum, acc_count, acc_first = (job.workspace or Workspace()).take(rows, cols)
    ox, oy, res, _, _ = job.geometry
    params = np.zeros(ck.N_PARAMS, dtype=np.float64)
    params[ck.G_OX] = ox + job.col0 * res
    params[ck.G_OY] = oy + job.row0 * res
    params[ck.G_RES] = res
    params[ck.L0] = job.l0
    for piece in job.pieces:
        params[ck.S_OX] = piece.origin_x_m
        params[ck.S_OY] = piece.origin_y_m
        params[ck.S_RES] = piece.resolution_m
        params[ck.S_PX] = piece.pose.x_m
        params[ck.S_PY] = piece.pose.y_m
        params[ck.S_PTH] = piece.pose.theta_rad
        ck.accumulate(
            acc_sum,
            acc_count,
            acc_first,
            np.ascontiguousarray(piece.logodds, dtype=np.float32),
            np.ascontiguousarray(piece.known, dtype=np.bool_),
            params,
        )
    lo, stamps = (
        job.workspace.output(rows, cols)
        if job.workspace is not None
        else (
            np.empty((rows, cols), dtype=np.float32),
            np.empty((rows, cols), dtype=np.int32),
        )
    )
    ck.finalize(acc_sum, acc_count, acc_first, job.l0, job.lmin, job.lmax, lo, stamps)
    return lo, stamps


def run(job: ComposeJob, live: OccupancyGrid) -> ComposeResult:
    """Compose the job's region and compare it with ``live`` (which may be written while
    this runs: a torn read only affects tiles the scans since ``prepare`` touch, and
    :func:`apply` reports those anyway)."""
    lo, stamps = compose_region(job)
    sl = (slice(job.row0, job.row1), slice(job.col0, job.col1))
    per_tile = ck.diff_tiles(lo, stamps, live.logodds[sl], live.stamps[sl], job.tile_size)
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
