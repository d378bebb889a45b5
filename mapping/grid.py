"""Log-odds occupancy grid (the paper's Bayesian grid map) with change tracking.

Layout follows ROS ``nav_msgs/OccupancyGrid``: row-major, row 0 is the lowest y, cell
(col, row) covers ``[origin_x_m + col * res, origin_x_m + (col + 1) * res)`` (and likewise in
y), so bounds are half-open. ``logodds`` holds the absolute log-odds of every cell (float32);
``p_init`` gives the prior ``l0`` and a measurement adds ``logit(p) - l0`` (the standard
recursive form of Bayes' rule), clamped to ``[logit(p_clamp_min), logit(p_clamp_max)]``.

Inverse sensor model (paper Table 1): the cell holding a beam's end point gets ``p_hit``
(high), every cell the beam passes through before it gets ``p_miss`` (low), whatever the
cell held before. Within one scan each cell is updated at most once and a hit beats a
pass-through. A beam without a hit leaves its end cell alone as well: a free ray that ends
on an echo (a reading beyond ``d_th``, see ``mapping.preprocess``) ends in the cell of the
surface that returned it, and clearing that cell would erase the wall it saw (in the default
sim-eval run that was the most common way a seen wall cell ended up free); a no-return's
end is only where trust in it stops, so its end cell holds no evidence either way.
With ``distance_fade_m > 0`` an update at distance d from the laser is scaled by
``1 / (1 + d / distance_fade_m)`` (far readings are less certain).

Each beam walks the cells of the Bresenham line (8-connected) from the laser's cell to its end
cell, clipped to the map; a hit outside the map is dropped and counted (``growth="fixed"``),
or the map first grows in whole tiles to hold it (``growth="grow"``, up to ``max_cells``).
The work per scan is O(cells on its rays): nothing here walks the whole grid per scan.

Unknown cells are the ones no scan (or loaded map) has ever touched, tracked by the kernel's
per-cell stamps rather than by comparing log-odds with ``l0``: evidence that happens to
cancel out is still evidence.

Change tracking: ``integrate`` returns the tiles (``tile_size`` x ``tile_size`` cells, tile
(tc, tr) starting at cell (tc * tile_size, tr * tile_size)) it changed and the map
``version``, which increases whenever the map changes (never decreases).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from mapping import grid_kernel
from mapping.grid_config import GridConfig, logit
from mapping.grid_mirror import Mirror
from mapping.grid_readout import ReadOut
from mapping.grid_region import RegionWrites
from mapping.types import Beams, Pose2D

__all__ = ["ChangeSet", "GridConfig", "Mirror", "OccupancyGrid", "logit"]

Float32Array = npt.NDArray[np.float32]

#: Stamps live in int32; renumber well before 2 * scan_id + 1 would overflow.
_MAX_SCAN_ID = (2**31 - 1) // 2 - 1


@dataclass(frozen=True, slots=True)
class ChangeSet:
    """What one ``integrate`` changed: tiles as (tile col, tile row), the version after it,
    hit points dropped outside the map in this scan, and whether the grid grew (clients must
    re-fetch the whole snapshot: origin, width and height changed)."""

    version: int
    tiles: frozenset[tuple[int, int]]
    dropped_points: int
    grew: bool


class OccupancyGrid(ReadOut, RegionWrites):
    """A log-odds occupancy grid; see the module docstring for layout and model.

    Attributes: ``resolution_m``, ``origin_x_m``, ``origin_y_m``, ``width``, ``height``,
    ``logodds`` (float32 ``[height, width]``), ``tile_size``, ``version``, ``dropped_points``.
    Treat them as read-only; change the map through ``integrate`` or a ``from_*`` constructor.

    Threads: one writer at a time. ``integrate`` releases the GIL inside the kernel, so a
    reader in another thread may see a scan half applied, and after a growth the arrays are
    new objects; a reader that needs a consistent picture takes ``copy()`` under the
    writer's lock.
    """

    def __init__(self, config: GridConfig | None = None) -> None:
        self.config = config if config is not None else GridConfig()
        cfg = self.config
        self.resolution_m = cfg.resolution_m
        self.origin_x_m, self.origin_y_m = cfg.resolved_origin()
        self.width = cfg.width_cells
        self.height = cfg.height_cells
        self.tile_size = cfg.tile_size
        self._tile_shift = cfg.tile_size.bit_length() - 1
        self.version = 0
        self.dropped_points = 0
        self._l0 = logit(cfg.p_init)
        self.logodds: Float32Array = np.full((self.height, self.width), self._l0, dtype=np.float32)
        self._stamps = np.zeros((self.height, self.width), dtype=np.int32)
        self._scan_id = 0
        self._set_model()

    def _set_model(self) -> None:
        cfg = self.config
        self._params = np.zeros(grid_kernel.N_PARAMS, dtype=np.float64)
        self._params[grid_kernel.P_LHIT] = logit(cfg.p_hit) - self._l0
        self._params[grid_kernel.P_LMISS] = logit(cfg.p_miss) - self._l0
        self._params[grid_kernel.P_LMIN] = logit(cfg.p_clamp_min)
        self._params[grid_kernel.P_LMAX] = logit(cfg.p_clamp_max)
        self._params[grid_kernel.P_FADE] = cfg.distance_fade_m
        self._alloc_tiles()

    def _alloc_tiles(self) -> None:
        ts = self.tile_size
        self.tiles_x = -(-self.width // ts)
        self.tiles_y = -(-self.height // ts)
        self._tile_stamps = np.zeros(self.tiles_x * self.tiles_y, dtype=np.int32)
        self._changed = np.zeros((self.tiles_x * self.tiles_y, 2), dtype=np.int64)
        self._params[grid_kernel.P_OX] = self.origin_x_m
        self._params[grid_kernel.P_OY] = self.origin_y_m
        self._params[grid_kernel.P_RES] = self.resolution_m

    # --- coordinates -------------------------------------------------------------------

    def world_to_cell(self, x_m: float, y_m: float) -> tuple[int, int] | None:
        """(col, row) of the cell containing the world point, or None outside the map.

        Uses the same arithmetic as the integration kernel, so a point maps to the cell that
        integration would update.
        """
        inv = 1.0 / self.resolution_m
        gx = (x_m - self.origin_x_m) * inv
        gy = (y_m - self.origin_y_m) * inv
        if not (0.0 <= gx < self.width and 0.0 <= gy < self.height):
            return None
        return int(gx), int(gy)

    def cell_to_world(self, col: int, row: int) -> tuple[float, float]:
        """World position (m) of the centre of cell (col, row)."""
        return (
            self.origin_x_m + (col + 0.5) * self.resolution_m,
            self.origin_y_m + (row + 0.5) * self.resolution_m,
        )

    # --- integration -------------------------------------------------------------------

    def integrate(
        self,
        sensor_pose: Pose2D,
        beams: Beams,
        track_tiles: bool = True,
        mirror: Mirror | None = None,
    ) -> ChangeSet:
        """Fold one preprocessed scan into the map.

        Args:
            sensor_pose: T_world_laser (see ``mapping.frames.sensor_pose``).
            beams: the scan in the laser frame; ``hit`` beams mark their end cell occupied,
                every beam marks the cells before its end cell free.
            track_tiles: False leaves the returned tile set empty (a grid nobody streams,
                such as a submap, saves building it; the version still counts).
            mirror: a second grid (same resolution and sensor model, unrotated, its cells
                on this grid's cell lattice) that gets the same update of every cell of this
                grid the scan updates, in the same ray walk (``mapping.submaps``: the
                active submap). Its cells outside this grid are not touched.

        Returns:
            The tiles changed, the new version, the hits dropped outside the map and whether
            the grid grew.

        Raises:
            ValueError: non-finite pose, mismatched beam arrays, a negative or non-finite range
                or a non-finite angle; the grid is left unchanged.
        """
        sx, sy, th = sensor_pose.x_m, sensor_pose.y_m, sensor_pose.theta_rad
        if not (math.isfinite(sx) and math.isfinite(sy) and math.isfinite(th)):
            raise ValueError(f"sensor pose must be finite, got {sensor_pose}")
        angles = np.ascontiguousarray(beams.angles_rad, dtype=np.float64)
        ranges = np.ascontiguousarray(beams.ranges_m, dtype=np.float64)
        hit = np.ascontiguousarray(beams.hit, dtype=np.bool_)
        n = angles.shape[0]
        if angles.ndim != 1 or ranges.shape != (n,) or hit.shape != (n,):
            raise ValueError(
                f"beam arrays must be 1-D and equally long, got {angles.shape}, {ranges.shape}, {hit.shape}"
            )
        grew = False
        if self.config.growth == "grow" and n:
            # Growth looks at the beams before the kernel does, so check them here first.
            bad = ~((ranges >= 0) & (ranges <= grid_kernel.MAX_RANGE_M) & np.isfinite(angles))
            if bad.any():
                self._reject(int(np.argmax(bad)), angles, ranges)
            grew = self._grow_for(sx, sy, th, angles, ranges)
        self._scan_id += 1
        if self._scan_id > _MAX_SCAN_ID:
            self._renumber()
        m_lo, m_stamps, m_dc, m_dr = grid_kernel.NO_MIRROR_LO, grid_kernel.NO_MIRROR_STAMPS, 0, 0
        if mirror is not None:  # after a growth: the offset is in this grid's current cells
            m_lo, m_stamps, m_dc, m_dr = mirror.target(self)
        p = self._params
        p[grid_kernel.P_SX] = sx
        p[grid_kernel.P_SY] = sy
        p[grid_kernel.P_STHETA] = th
        n_changed, dropped = grid_kernel.integrate_scan(
            self.logodds,
            self._stamps,
            self._tile_stamps,
            self._changed,
            self._scan_id,
            p,
            angles,
            ranges,
            hit,
            self._tile_shift,
            self.tiles_x,
            m_lo,
            m_stamps,
            m_dc,
            m_dr,
        )
        if n_changed < 0:
            self._reject(dropped, angles, ranges)
        tiles = frozenset(map(tuple, self._changed[:n_changed].tolist())) if track_tiles else frozenset()
        if n_changed and not grew:  # a growth has bumped the version already
            self.version += 1
        self.dropped_points += dropped
        return ChangeSet(self.version, tiles, dropped, grew)  # type: ignore[arg-type]

    @staticmethod
    def _reject(i: int, angles: npt.NDArray[np.float64], ranges: npt.NDArray[np.float64]) -> None:
        raise ValueError(
            f"beam {i}: range {ranges[i]} m / angle {angles[i]} rad: ranges must be within "
            f"0..{grid_kernel.MAX_RANGE_M:g} m and angles finite"
        )

    def _renumber(self) -> None:
        # Once every ~10^9 scans: keep "observed" (stamp 1) and restart the counter.
        self._stamps[self._stamps != 0] = 1
        self._tile_stamps[:] = 0
        self._scan_id = 1

    def _grow_for(
        self,
        sx: float,
        sy: float,
        th: float,
        angles: npt.NDArray[np.float64],
        ranges: npt.NDArray[np.float64],
    ) -> bool:
        """Grow in whole tiles so the sensor and every beam end fit; False if no growth."""
        xs = sx + ranges * np.cos(th + angles)
        ys = sy + ranges * np.sin(th + angles)
        res = self.resolution_m
        # A small margin: numpy's and the kernel's cos/sin may differ in the last bit.
        eps = 1e-6
        gx_lo = (min(float(xs.min()), sx) - self.origin_x_m) / res - eps
        gx_hi = (max(float(xs.max()), sx) - self.origin_x_m) / res + eps
        gy_lo = (min(float(ys.min()), sy) - self.origin_y_m) / res - eps
        gy_hi = (max(float(ys.max()), sy) - self.origin_y_m) / res + eps
        ts = self.tile_size
        left = math.ceil(-gx_lo / ts) if gx_lo < 0 else 0
        bottom = math.ceil(-gy_lo / ts) if gy_lo < 0 else 0
        right = math.ceil((gx_hi + 1 - self.width) / ts) if gx_hi >= self.width else 0
        top = math.ceil((gy_hi + 1 - self.height) / ts) if gy_hi >= self.height else 0
        if not (left or bottom or right or top):
            return False
        new_w = self.width + (left + right) * ts
        new_h = self.height + (bottom + top) * ts
        if new_w * new_h > self.config.max_cells:
            return False  # the kernel drops (and counts) what does not fit
        self.resize(left * ts, bottom * ts, new_w, new_h)
        return True

    def resize(self, shift_cols: int, shift_rows: int, new_width: int, new_height: int) -> None:
        """Re-allocate the grid so old cell (c, r) becomes (c + shift_cols, r + shift_rows).

        Used by growth (shifts are whole tiles, so tile indices move by whole tiles too); data
        outside the new bounds is lost, so callers only grow. Bumps the version.
        """
        logodds = np.full((new_height, new_width), self._l0, dtype=np.float32)
        stamps = np.zeros((new_height, new_width), dtype=np.int32)
        logodds[shift_rows : shift_rows + self.height, shift_cols : shift_cols + self.width] = self.logodds
        stamps[shift_rows : shift_rows + self.height, shift_cols : shift_cols + self.width] = self._stamps
        self.logodds = logodds
        self._stamps = stamps
        self.origin_x_m -= shift_cols * self.resolution_m
        self.origin_y_m -= shift_rows * self.resolution_m
        self.width = new_width
        self.height = new_height
        self._alloc_tiles()
        self.version += 1

    @classmethod
    def wrap(
        cls,
        logodds: Float32Array,
        stamps: npt.NDArray[np.int32],
        resolution_m: float,
        origin_x_m: float,
        origin_y_m: float,
        config: GridConfig,
    ) -> OccupancyGrid:
        """A grid over the given arrays without copying them (float32 log-odds already
        within the clamp bounds, int32 stamps 0/1); the caller hands them over."""
        h, w = logodds.shape
        cfg = replace(
            config,
            width_cells=w,
            height_cells=h,
            resolution_m=resolution_m,
            origin_x_m=origin_x_m,
            origin_y_m=origin_y_m,
            max_cells=max(config.max_cells, w * h),
        )
        grid = cls.__new__(cls)
        grid.config = cfg
        grid.resolution_m = resolution_m
        grid.origin_x_m, grid.origin_y_m = origin_x_m, origin_y_m
        grid.width, grid.height = w, h
        grid.tile_size = cfg.tile_size
        grid._tile_shift = cfg.tile_size.bit_length() - 1
        grid.version = 0
        grid.dropped_points = 0
        grid._l0 = logit(cfg.p_init)
        grid.logodds = logodds
        grid._stamps = stamps
        grid._scan_id = 0
        grid._set_model()
        return grid

    # --- copies and construction ---------------------------------------------------------

    def copy(self) -> OccupancyGrid:
        """An independent deep copy (same config, data, version and counters)."""
        other = OccupancyGrid.__new__(OccupancyGrid)
        other.__dict__.update(self.__dict__)
        other.logodds = self.logodds.copy()
        other._stamps = self._stamps.copy()
        other._params = self._params.copy()
        other._tile_stamps = self._tile_stamps.copy()
        other._changed = self._changed.copy()
        return other

    @classmethod
    def from_logodds(
        cls,
        logodds: npt.ArrayLike,
        known: npt.ArrayLike,
        resolution_m: float,
        origin_x_m: float,
        origin_y_m: float,
        config: GridConfig | None = None,
    ) -> OccupancyGrid:
        """A grid holding the given log-odds (clamped) where ``known``, unknown elsewhere.

        ``config`` supplies the sensor model and growth policy; its size, resolution and
        origin are replaced by the arrays' shape and the given values.
        """
        lo = np.asarray(logodds, dtype=np.float32)
        kn = np.asarray(known, dtype=np.bool_)
        if lo.ndim != 2 or lo.shape != kn.shape or lo.size == 0:
            raise ValueError(f"log-odds {lo.shape} and known {kn.shape} must be equal non-empty 2-D shapes")
        if not np.isfinite(lo[kn]).all():
            raise ValueError("log-odds must be finite where known")
        base = config if config is not None else GridConfig()
        h, w = lo.shape
        cfg = GridConfig(
            width_cells=w,
            height_cells=h,
            resolution_m=resolution_m,
            origin_x_m=origin_x_m,
            origin_y_m=origin_y_m,
            p_init=base.p_init,
            p_hit=base.p_hit,
            p_miss=base.p_miss,
            distance_fade_m=base.distance_fade_m,
            p_clamp_min=base.p_clamp_min,
            p_clamp_max=base.p_clamp_max,
            growth=base.growth,
            tile_size=base.tile_size,
            max_cells=max(base.max_cells, w * h),
        )
        grid = cls(cfg)
        lmin, lmax = logit(cfg.p_clamp_min), logit(cfg.p_clamp_max)
        grid.logodds[kn] = np.clip(lo[kn], lmin, lmax)
        grid._stamps[kn] = 1
        return grid

    @classmethod
    def from_occupancy(
        cls,
        occupancy: npt.ArrayLike,
        resolution_m: float,
        origin_x_m: float,
        origin_y_m: float,
        config: GridConfig | None = None,
    ) -> OccupancyGrid:
        """A grid from an int8 occupancy array (-1 unknown, 0..100), e.g. a loaded map file.

        Known cells get ``logit(value / 100)`` clamped to the config's bounds, so a loaded
        free (0) or occupied (100) cell is as certain as the model allows and mapping can
        continue on it.
        """
        occ = np.asarray(occupancy)
        if occ.ndim != 2 or occ.size == 0:
            raise ValueError(f"occupancy must be a non-empty 2-D array, got shape {occ.shape}")
        occ = occ.astype(np.int16)
        bad = (occ != -1) & ((occ < 0) | (occ > 100))
        if bad.any():
            raise ValueError("occupancy values must be -1 (unknown) or 0..100")
        known = occ >= 0
        with np.errstate(divide="ignore"):
            p = np.clip(occ.astype(np.float64) / 100.0, 1e-9, 1 - 1e-9)
            lo = np.log(p / (1.0 - p))
        return cls.from_logodds(lo, known, resolution_m, origin_x_m, origin_y_m, config)
