"""Submaps: local log-odds grids, each rigid in the frame of one pose-graph node.

Every scan goes into the live global grid at its pose (exactly as without submaps, so the
live map and its change tracking are unchanged) and into the *active* submap. When the pose
graph is optimised (a loop closure), the anchors move; ``mapping.compose`` then rebuilds
the part of the global grid the moved submaps cover from every submap at its optimised pose.

A submap's cells are in its own frame ``F``, rigid with its anchor node (``frame_in_node``
is ``T_node_F``; ``pose`` is F's world pose, ``anchor_pose * frame_in_node``). Given the
live grid (:meth:`SubmapStore.integrate` with ``live``), F is the live grid's cell lattice
shifted by whole cells near the anchor, unrotated: while the anchor has not moved since the
submap started, a scan is then walked once for both grids (``mapping.grid_mirror``) and the
submap holds exactly the updates the live grid got. After its anchor moved (a closure while
it is active), or for a scan that reaches outside a fixed-size live grid, the scan is
integrated into each grid on its own, in F. Without ``live``, F is the anchor node's frame.

Each submap uses the global grid's sensor model, resolution and once-per-scan-per-cell
rule (it is an :class:`~mapping.grid.OccupancyGrid` driven by the same kernel); it grows in
whole tiles to hold its scans, so it is only as large as what its scans saw. A finished
submap (its anchor is no longer the newest) is cropped to its observed cells and keeps only
log-odds and the observed mask.

A submap is keyed by ``(generation, node)``: the generation changes when the pose source
starts a new graph (``set_pose``); submaps of an older generation keep their last pose. The
base layer (a loaded map) is a submap fixed in the world frame (generation -1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from mapping.grid import ChangeSet, OccupancyGrid
from mapping.grid_config import GridConfig
from mapping.grid_mirror import Mirror
from mapping.types import Beams, Pose2D

Float32Array = npt.NDArray[np.float32]
BoolArray = npt.NDArray[np.bool_]
SubmapKey = tuple[int, int]

#: The key of the fixed base layer (a loaded map).
BASE_KEY: SubmapKey = (-1, -1)


@dataclass(frozen=True, slots=True)
class SubmapConfig:
    """When submaps start and when a moved one is re-composed.

    ``keyframes_per_submap``: a new submap starts (anchored on the newest pose-graph node)
    once the graph has this many nodes past the active submap's anchor.
    ``tolerance_m``: a submap is re-composed when some point of it moves farther than this
    (translation plus rotation times its radius); None means half a grid cell.
    ``max_cells``: cap on one submap's cells (beyond it a scan's far ends are dropped).
    """

    keyframes_per_submap: int = 10
    tolerance_m: float | None = None
    tile_size: int = 32
    max_cells: int = 4_000_000

    def __post_init__(self) -> None:
        if self.keyframes_per_submap < 1:
            raise ValueError(f"keyframes_per_submap: must be >= 1, got {self.keyframes_per_submap}")
        if self.tolerance_m is not None and not (math.isfinite(self.tolerance_m) and self.tolerance_m > 0):
            raise ValueError(f"tolerance_m: must be a positive number, got {self.tolerance_m}")
        if self.tile_size < 1 or self.tile_size & (self.tile_size - 1):
            raise ValueError(f"tile_size: must be a power of two, got {self.tile_size}")


@dataclass(frozen=True, slots=True)
class Anchor:
    """Where a scan goes: submap ``(generation, node)`` whose frame is at world ``pose``
    when the scan's pose was estimated; ``node_poses`` (N x 3) when the graph was just
    optimised (every node's new pose), else None."""

    generation: int
    node: int
    pose: Pose2D
    node_poses: npt.NDArray[np.float64] | None = None


@dataclass(slots=True)
class Submap:
    """One local grid. ``grid`` while active; ``logodds``/``known`` once finished.

    ``pose``: the current world pose of the submap's frame (its anchor's pose times
    ``frame_in_node``); ``composed_pose``: the pose at which the submap's content is in the
    global grid. ``aligned``: (anchor pose, frame pose) while the submap is active and the
    frame is the live grid's lattice as long as the anchor is at that pose (a scan is then
    walked once for both grids); None otherwise.
    """

    key: SubmapKey
    pose: Pose2D
    resolution_m: float
    grid: OccupancyGrid | None
    logodds: Float32Array | None = None
    known: BoolArray | None = None
    origin_x_m: float = 0.0
    origin_y_m: float = 0.0
    composed_pose: Pose2D = field(default_factory=lambda: Pose2D(0.0, 0.0, 0.0))
    scans: int = 0
    frame_in_node: Pose2D = field(default_factory=lambda: Pose2D(0.0, 0.0, 0.0))
    aligned: tuple[Pose2D, Pose2D] | None = None

    def arrays(self) -> tuple[Float32Array, BoolArray, float, float]:
        """(log-odds, observed mask, origin x, origin y) in the submap frame; an active
        submap's arrays are copies (the loop keeps writing it)."""
        if self.grid is not None:
            g = self.grid
            return g.logodds.copy(), g.known_mask(), g.origin_x_m, g.origin_y_m
        assert self.logodds is not None and self.known is not None
        return self.logodds, self.known, self.origin_x_m, self.origin_y_m

    def extent(self) -> tuple[float, float, float, float]:
        """(x0, y0, x1, y1) of the submap rectangle in its own frame."""
        if self.grid is not None:
            g = self.grid
            return (
                g.origin_x_m,
                g.origin_y_m,
                g.origin_x_m + g.width * g.resolution_m,
                g.origin_y_m + g.height * g.resolution_m,
            )
        assert self.logodds is not None
        h, w = self.logodds.shape
        res = self.resolution_m
        return self.origin_x_m, self.origin_y_m, self.origin_x_m + w * res, self.origin_y_m + h * res

    def footprint(self, pose: Pose2D) -> tuple[float, float, float, float]:
        """World bounding box (x0, y0, x1, y1) of the submap placed at ``pose``."""
        x0, y0, x1, y1 = self.extent()
        c, s = math.cos(pose.theta_rad), math.sin(pose.theta_rad)
        xs = [pose.x_m + c * x - s * y for x in (x0, x1) for y in (y0, y1)]
        ys = [pose.y_m + s * x + c * y for x in (x0, x1) for y in (y0, y1)]
        return min(xs), min(ys), max(xs), max(ys)

    def radius_m(self) -> float:
        """Distance from the anchor to the farthest corner of the submap."""
        x0, y0, x1, y1 = self.extent()
        return max(math.hypot(x, y) for x in (x0, x1) for y in (y0, y1))

    def finish(self) -> None:
        """Drop the integration state: crop to the observed cells, keep log-odds + mask."""
        g = self.grid
        if g is None:
            return
        known = g.known_mask()
        rows = np.flatnonzero(known.any(axis=1))
        cols = np.flatnonzero(known.any(axis=0))
        if rows.size == 0:
            r0 = r1 = c0 = c1 = 0
        else:
            r0, r1, c0, c1 = int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1
        res = g.resolution_m
        self.logodds = (
            np.ascontiguousarray(g.logodds[r0:r1, c0:c1]) if rows.size else np.zeros((1, 1), np.float32)
        )
        self.known = np.ascontiguousarray(known[r0:r1, c0:c1]) if rows.size else np.zeros((1, 1), np.bool_)
        self.origin_x_m = g.origin_x_m + c0 * res
        self.origin_y_m = g.origin_y_m + r0 * res
        self.grid = None
        self.aligned = None

    def nbytes(self) -> int:
        if self.grid is not None:
            return int(self.grid.logodds.nbytes) * 2
        assert self.logodds is not None and self.known is not None
        return int(self.logodds.nbytes + self.known.nbytes)


def moved_by(a: Pose2D, b: Pose2D, radius_m: float) -> float:
    """Upper bound of how far any point within ``radius_m`` of the anchor moves from a to b."""
    dth = abs(math.remainder(a.theta_rad - b.theta_rad, 2.0 * math.pi))
    return math.hypot(a.x_m - b.x_m, a.y_m - b.y_m) + dth * radius_m


class SubmapStore:
    """The submaps of one map (see the module docstring). Written by one thread (the
    mapper's integrating thread); composition reads ``arrays()`` snapshots.

    Args:
        grid_config: the global grid's config (sensor model and resolution are reused).
        config: submap policy.
    """

    def __init__(self, grid_config: GridConfig, config: SubmapConfig | None = None) -> None:
        self.grid_config = grid_config
        self.config = config if config is not None else SubmapConfig()
        self.submaps: dict[SubmapKey, Submap] = {}
        self.active: Submap | None = None
        #: set when node poses changed since the last composition was prepared
        self.dirty = False
        self._reach_m = 0.0  # the longest beam seen: the size new submaps start with

    @property
    def tolerance_m(self) -> float:
        t = self.config.tolerance_m
        return 0.5 * self.grid_config.resolution_m if t is None else t

    def _local_config(self, reach_m: float) -> GridConfig:
        """A local grid centred on the anchor that holds a scan of ``reach_m`` from it
        (so a new submap rarely has to grow for its first scans)."""
        g = self.grid_config
        ts = self.config.tile_size
        half = ts * max(1, math.ceil(reach_m / g.resolution_m / ts) + 1)
        while 4 * half * half > max(self.config.max_cells, 4 * ts * ts):
            half -= ts
        return GridConfig(
            width_cells=2 * half,
            height_cells=2 * half,
            resolution_m=g.resolution_m,
            origin_x_m=-half * g.resolution_m,
            origin_y_m=-half * g.resolution_m,
            p_init=g.p_init,
            p_hit=g.p_hit,
            p_miss=g.p_miss,
            distance_fade_m=g.distance_fade_m,
            p_clamp_min=g.p_clamp_min,
            p_clamp_max=g.p_clamp_max,
            growth="fixed",
            tile_size=ts,
            max_cells=max(self.config.max_cells, 4 * ts * ts),
        )

    def set_base(self, grid: OccupancyGrid) -> None:
        """Make ``grid`` (a loaded map, world frame) the fixed base layer the submaps add to."""
        known = grid.known_mask()
        base = Submap(
            BASE_KEY,
            Pose2D(0.0, 0.0, 0.0),
            grid.resolution_m,
            None,
            grid.logodds.copy(),
            known,
            grid.origin_x_m,
            grid.origin_y_m,
        )
        self.submaps[BASE_KEY] = base

    def integrate(
        self, sensor_world: Pose2D, beams: Beams, anchor: Anchor, live: OccupancyGrid | None = None
    ) -> ChangeSet | None:
        """Integrate one scan (laser pose in the world) into the submap ``anchor`` names
        (the active one; a new anchor finishes it and starts the next) and, given ``live``,
        into the live grid too; returns the live grid's change (None without ``live``)."""
        sub = self.active
        if sub is None or sub.key[0] != anchor.generation or sub.key[1] != anchor.node:
            sub = self._start(anchor, beams, live)
        grid = sub.grid
        assert grid is not None
        sub.scans += 1
        n = beams.ranges_m.shape[0]
        reach = float(beams.ranges_m.max()) if n else 0.0  # not finite: the kernel rejects it
        own = sub.key == (anchor.generation, anchor.node)
        if own and sub.aligned is not None and anchor.pose == sub.aligned[0] and live is not None:
            # The frame is the live lattice shifted by whole cells: one walk for both grids.
            fx, fy = sub.aligned[1].x_m, sub.aligned[1].y_m
            local = Pose2D(sensor_world.x_m - fx, sensor_world.y_m - fy, sensor_world.theta_rad)
            self._fit(grid, local, reach)
            if live.config.growth == "grow" or self._inside(live, sensor_world, reach):
                return live.integrate(sensor_world, beams, mirror=Mirror(grid, fx, fy))
        else:
            # The scan in the submap frame: frame^-1 * sensor (inlined: this runs per scan).
            fp = anchor.pose.compose(sub.frame_in_node) if own else sub.pose
            c, s = math.cos(fp.theta_rad), math.sin(fp.theta_rad)
            dx, dy = sensor_world.x_m - fp.x_m, sensor_world.y_m - fp.y_m
            local = Pose2D(c * dx + s * dy, -s * dx + c * dy, sensor_world.theta_rad - fp.theta_rad)
            self._fit(grid, local, reach)
        grid.integrate(local, beams, track_tiles=False)
        return live.integrate(sensor_world, beams) if live is not None else None

    @staticmethod
    def _inside(grid: OccupancyGrid, sensor: Pose2D, reach: float) -> bool:
        """Is every ray within ``reach`` of the sensor inside ``grid`` (so one walk clipped
        to it misses nothing)?"""
        x0 = grid.origin_x_m
        y0 = grid.origin_y_m
        x1 = x0 + grid.width * grid.resolution_m
        y1 = y0 + grid.height * grid.resolution_m
        inside_x = x0 < sensor.x_m - reach and sensor.x_m + reach < x1
        return inside_x and y0 < sensor.y_m - reach and sensor.y_m + reach < y1

    def _start(self, anchor: Anchor, beams: Beams, live: OccupancyGrid | None) -> Submap:
        key = (anchor.generation, anchor.node)
        existing = self.submaps.get(key)
        if existing is not None and existing.grid is None:
            # A finished submap named again: keep adding to the active one instead.
            assert self.active is not None
            return self.active
        if self.active is not None:
            self.active.finish()
        reach = float(beams.ranges_m.max()) if beams.ranges_m.shape[0] else 0.0
        self._reach_m = max(self._reach_m, reach if math.isfinite(reach) else 0.0)
        fresh = OccupancyGrid(self._local_config(self._reach_m))
        frame: Pose2D = anchor.pose
        aligned: tuple[Pose2D, Pose2D] | None = None
        if live is not None and live.resolution_m == fresh.resolution_m:
            # The live lattice's cell corner nearest the anchor, unrotated (see the module doc).
            res = live.resolution_m
            fx = live.origin_x_m + round((anchor.pose.x_m - live.origin_x_m) / res) * res
            fy = live.origin_y_m + round((anchor.pose.y_m - live.origin_y_m) / res) * res
            frame = Pose2D(fx, fy, 0.0)
            aligned = (anchor.pose, frame)
        sub = Submap(
            key,
            frame,
            fresh.resolution_m,
            fresh,
            composed_pose=frame,
            frame_in_node=anchor.pose.inverse().compose(frame),
            aligned=aligned,
        )
        self.submaps[key] = sub
        self.active = sub
        return sub

    def _fit(self, grid: OccupancyGrid, local: Pose2D, reach: float) -> None:
        """Grow the local grid (whole tiles, with a margin) so rays of ``reach`` fit."""
        if not (math.isfinite(reach) and reach >= 0.0):
            return  # the kernel rejects the scan
        res = grid.resolution_m
        ts = grid.tile_size
        gx0 = (local.x_m - reach - grid.origin_x_m) / res - 1
        gx1 = (local.x_m + reach - grid.origin_x_m) / res + 1
        gy0 = (local.y_m - reach - grid.origin_y_m) / res - 1
        gy1 = (local.y_m + reach - grid.origin_y_m) / res + 1
        if gx0 >= 0 and gy0 >= 0 and gx1 < grid.width and gy1 < grid.height:
            return
        # A margin of a quarter of the current size, so a submap that keeps growing is
        # re-allocated O(log size) times, not once per tile.
        mx = max(1, grid.width // ts // 4)
        my = max(1, grid.height // ts // 4)
        left = math.ceil(-gx0 / ts) + mx if gx0 < 0 else 0
        bottom = math.ceil(-gy0 / ts) + my if gy0 < 0 else 0
        right = math.ceil((gx1 + 1 - grid.width) / ts) + mx if gx1 >= grid.width else 0
        top = math.ceil((gy1 + 1 - grid.height) / ts) + my if gy1 >= grid.height else 0
        new_w = grid.width + (left + right) * ts
        new_h = grid.height + (bottom + top) * ts
        if new_w * new_h > self.config.max_cells:
            return
        grid.resize(left * ts, bottom * ts, new_w, new_h)

    def update_poses(self, generation: int, node_poses: npt.NDArray[np.float64]) -> None:
        """New optimised poses of the nodes of ``generation`` (row i = node i)."""
        n = node_poses.shape[0]
        for (gen, node), sub in self.submaps.items():
            if gen == generation and 0 <= node < n:
                x, y, t = (float(v) for v in node_poses[node])
                node_pose = Pose2D(x, y, t)
                if sub.aligned is not None and node_pose == sub.aligned[0]:
                    sub.pose = sub.aligned[1]  # exactly where it started, not a rounded product
                else:
                    sub.pose = node_pose.compose(sub.frame_in_node)
        self.dirty = True

    def moved(self) -> list[Submap]:
        """Submaps whose current pose is more than the tolerance away from where they are
        composed."""
        tol = self.tolerance_m
        return [
            s
            for s in self.submaps.values()
            if s.key != BASE_KEY and moved_by(s.pose, s.composed_pose, s.radius_m()) > tol
        ]

    def nbytes(self) -> int:
        """Memory held by the submaps' cells."""
        return sum(s.nbytes() for s in self.submaps.values())
