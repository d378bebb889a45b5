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


@dataclass(slots=True)
class ComposeResult:
    """The composed region and the tiles in which it differs from the live grid."""

    job: ComposeJob
    logodds: Float32Array
    known: BoolArray
    tiles: set[TileKey]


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


def prepare(store: SubmapStore, grid: OccupancyGrid, force: bool = False) -> ComposeJob | None:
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
    )


def compose_region(job: ComposeJob) -> tuple[Float32Array, BoolArray]:
    """The region's log-odds (float32) and observed mask from the job's pieces."""
    rows, cols = job.row1 - job.row0, job.col1 - job.col0
    acc_sum = np.zeros((rows, cols), dtype=np.float64)
    acc_count = np.zeros((rows, cols), dtype=np.int32)
    acc_first = np.zeros((rows, cols), dtype=np.float32)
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
    known = acc_count > 0
    summed = np.clip(job.l0 + acc_sum, job.lmin, job.lmax).astype(np.float32)
    lo = np.where(acc_count == 1, acc_first, summed)
    lo[~known] = np.float32(job.l0)
    return np.ascontiguousarray(lo, dtype=np.float32), known


def changed_tiles(
    col0: int, row0: int, tile_size: int, a: Float32Array, ka: BoolArray, b: Float32Array, kb: BoolArray
) -> set[TileKey]:
    """Global tiles in which region arrays ``a``/``ka`` and ``b``/``kb`` differ (the region
    starts on a tile corner ``(col0, row0)``)."""
    diff = (a != b) | (ka != kb)
    rows, cols = diff.shape
    ts = tile_size
    ty, tx = -(-rows // ts), -(-cols // ts)
    padded = np.zeros((ty * ts, tx * ts), dtype=np.bool_)
    padded[:rows, :cols] = diff
    per_tile = padded.reshape(ty, ts, tx, ts).any(axis=(1, 3))
    tr, tc = np.nonzero(per_tile)
    return {(int(c) + col0 // ts, int(r) + row0 // ts) for r, c in zip(tr, tc, strict=True)}


def run(job: ComposeJob, live: OccupancyGrid) -> ComposeResult:
    """Compose the job's region and compare it with ``live`` (which may be written while
    this runs: a torn read only affects tiles the scans since ``prepare`` touch, and
    :func:`apply` reports those anyway)."""
    lo, known = compose_region(job)
    sl = (slice(job.row0, job.row1), slice(job.col0, job.col1))
    tiles = changed_tiles(
        job.col0, job.row0, job.tile_size, lo, known, live.logodds[sl], live.known_mask()[sl]
    )
    return ComposeResult(job, lo, known, tiles)


def apply(
    result: ComposeResult, grid: OccupancyGrid, since: Iterable[tuple[Pose2D, Beams]]
) -> set[TileKey] | None:
    """Write the composed region into ``grid`` after integrating into it the scans
    ``since`` the job was prepared (laser pose in the world, beams); returns the changed
    tiles, or None (nothing written) when the grid's geometry changed since ``prepare``."""
    job = result.job
    if _geometry(grid) != job.geometry:
        return None
    ox, oy, res, _, _ = job.geometry
    region = OccupancyGrid.from_logodds(
        result.logodds,
        result.known,
        res,
        ox + job.col0 * res,
        oy + job.row0 * res,
        dataclasses.replace(grid.config, growth="fixed"),
    )
    tiles = set(result.tiles)
    t0c, t0r = job.col0 // job.tile_size, job.row0 // job.tile_size
    for pose, beams in since:
        change = region.integrate(pose, beams)
        tiles.update((tc + t0c, tr + t0r) for tc, tr in change.tiles)
    grid.write_region(job.col0, job.row0, region.logodds, region.known_mask())
    return tiles
