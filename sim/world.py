"""The simulated world: a boolean occupancy grid, raycasts into it, and terrain attitude.

Grid layout matches ``mapping.grid.OccupancyGrid``: ``occupied[row, col]``, row 0 is the
lowest y, ``origin_x_m``/``origin_y_m`` is the world position of cell (0, 0)'s lower-left
corner. Terrain is a list of ``Ramp`` rectangles; outside them the floor is level.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mapping.types import BoolArray, FloatArray, Pose2D
from sim.raycast import cast_rays


@dataclass(frozen=True, slots=True)
class Ramp:
    """A planar ramp over the axis-aligned rectangle [x0, x1) x [y0, y1) (metres).

    ``uphill_rad`` is the world direction in which the floor rises, ``slope_rad`` its
    inclination. The ramp carries no obstacles; it only tilts the robot.
    """

    x0_m: float
    y0_m: float
    x1_m: float
    y1_m: float
    slope_rad: float
    uphill_rad: float

    def contains(self, x_m: float, y_m: float) -> bool:
        return self.x0_m <= x_m < self.x1_m and self.y0_m <= y_m < self.y1_m


@dataclass(frozen=True)
class World:
    """An occupancy world. ``occupied`` is ``[height, width]`` bool, row 0 = lowest y."""

    occupied: BoolArray
    resolution_m: float
    origin_x_m: float = 0.0
    origin_y_m: float = 0.0
    ramps: tuple[Ramp, ...] = ()
    start_pose: Pose2D = field(default_factory=lambda: Pose2D(0.0, 0.0, 0.0))
    name: str = "world"

    def __post_init__(self) -> None:
        if self.occupied.ndim != 2 or self.occupied.dtype != np.bool_:
            raise ValueError("occupied must be a 2-D bool array")
        if not self.resolution_m > 0.0:
            raise ValueError(f"resolution_m must be positive, got {self.resolution_m}")

    @property
    def height(self) -> int:
        return int(self.occupied.shape[0])

    @property
    def width(self) -> int:
        return int(self.occupied.shape[1])

    def world_to_cell(self, x_m: float, y_m: float) -> tuple[int, int] | None:
        """(col, row) of the cell holding the point, or None outside (half-open bounds)."""
        col = math.floor((x_m - self.origin_x_m) / self.resolution_m)
        row = math.floor((y_m - self.origin_y_m) / self.resolution_m)
        if 0 <= col < self.width and 0 <= row < self.height:
            return col, row
        return None

    def cell_to_world(self, col: int, row: int) -> tuple[float, float]:
        """World position of a cell's centre."""
        return (
            self.origin_x_m + (col + 0.5) * self.resolution_m,
            self.origin_y_m + (row + 0.5) * self.resolution_m,
        )

    def is_occupied(self, x_m: float, y_m: float) -> bool:
        """True inside an occupied cell; outside the grid counts as free."""
        cell = self.world_to_cell(x_m, y_m)
        return cell is not None and bool(self.occupied[cell[1], cell[0]])

    def raycast(self, x_m: float, y_m: float, angles_rad: FloatArray, max_range_m: float) -> FloatArray:
        """Distance in metres from (x, y) along each world angle to the first occupied cell.

        Rays that hit nothing within ``max_range_m`` give ``inf``. A start point inside an
        occupied cell gives 0 for every ray.
        """
        res = self.resolution_m
        t = cast_rays(
            self.occupied,
            (x_m - self.origin_x_m) / res,
            (y_m - self.origin_y_m) / res,
            np.ascontiguousarray(angles_rad, dtype=np.float64),
            max_range_m / res,
        )
        result: FloatArray = t * res
        return result

    def attitude(self, x_m: float, y_m: float, theta_rad: float) -> tuple[float, float]:
        """Terrain (pitch_rad, roll_rad) of a robot at (x, y) heading ``theta_rad``.

        REP-103 body frame (x forward, y left, z up): positive pitch is nose down, positive
        roll is the left side up. Level floor gives (0, 0).
        """
        for ramp in self.ramps:
            if ramp.contains(x_m, y_m):
                rel = theta_rad - ramp.uphill_rad
                return -ramp.slope_rad * math.cos(rel), ramp.slope_rad * math.sin(-rel)
        return 0.0, 0.0

    def occupied_points(self) -> FloatArray:
        """World (x, y) centres of every occupied cell, shape [n, 2]."""
        rows, cols = np.nonzero(self.occupied)
        pts = np.empty((rows.size, 2), dtype=np.float64)
        pts[:, 0] = self.origin_x_m + (cols + 0.5) * self.resolution_m
        pts[:, 1] = self.origin_y_m + (rows + 0.5) * self.resolution_m
        return pts


class _Painter:
    """Draws axis-aligned boxes and discs into a bool grid given in metres."""

    def __init__(self, width_m: float, height_m: float, resolution_m: float) -> None:
        self.res = resolution_m
        self.grid = np.zeros((round(height_m / resolution_m), round(width_m / resolution_m)), dtype=bool)

    def box(self, x0: float, y0: float, x1: float, y1: float) -> None:
        c0, c1 = round(x0 / self.res), max(round(x1 / self.res), round(x0 / self.res) + 1)
        r0, r1 = round(y0 / self.res), max(round(y1 / self.res), round(y0 / self.res) + 1)
        self.grid[r0:r1, c0:c1] = True

    def clear(self, x0: float, y0: float, x1: float, y1: float) -> None:
        self.grid[
            round(y0 / self.res) : round(y1 / self.res), round(x0 / self.res) : round(x1 / self.res)
        ] = False

    def disc(self, x: float, y: float, radius_m: float) -> None:
        """A disc; anything thinner than a cell still marks the one cell holding its centre."""
        col, row = int(x / self.res), int(y / self.res)
        self.grid[row, col] = True
        reach = math.ceil(radius_m / self.res)
        for dr in range(-reach, reach + 1):
            for dc in range(-reach, reach + 1):
                cx, cy = (col + dc + 0.5) * self.res, (row + dr + 0.5) * self.res
                if math.hypot(cx - x, cy - y) <= radius_m:
                    self.grid[row + dr, col + dc] = True

    def chair(self, x: float, y: float) -> None:
        """A five-leg office chair base: thin legs on a 0.3 m circle, nothing in between."""
        for k in range(5):
            a = 2.0 * math.pi * k / 5.0
            self.disc(x + 0.3 * math.cos(a), y + 0.3 * math.sin(a), 0.015)

    def table(self, x: float, y: float, w: float, d: float) -> None:
        """A table seen at laser height: four 5 cm legs at its corners."""
        for lx, ly in ((x, y), (x + w, y), (x, y + d), (x + w, y + d)):
            self.box(lx, ly, lx + 0.05, ly + 0.05)


def corridor_office_world(resolution_m: float = 0.05) -> World:
    """The default world: a 24 m corridor with an office off it, like the paper's tests.

    Built procedurally and deterministically (no randomness): a 2.4 m wide corridor along
    x with pilasters on its walls, a 9 m x 7 m office above it through a 1.2 m door,
    desks, cabinets, a table and chairs with thin legs, a pillar, and a threshold ramp in
    the corridor that pitches the robot.
    """
    width_m, height_m = 26.0, 11.0
    p = _Painter(width_m, height_m, resolution_m)
    t = 0.15  # wall thickness
    # Corridor: interior x 1..25, y 1..3.4.
    p.box(1 - t, 1 - t, 25 + t, 1)
    p.box(1 - t, 3.4, 25 + t, 3.4 + t)
    p.box(1 - t, 1 - t, 1, 3.4 + t)
    p.box(25, 1 - t, 25 + t, 3.4 + t)
    # Pilasters along both corridor walls (door frames, columns): 0.3 m wide, 0.1 m deep,
    # staggered, so a laser sees where along the corridor it is.
    for x in (3.2, 9.2, 15.2, 21.2):
        p.box(x, 1.0, x + 0.3, 1.1)
    for x in (6.0, 10.4, 18.2, 23.4):
        p.box(x, 3.3, x + 0.3, 3.4)
    # Office: interior x 8..17, y 3.4+t .. 10.4, sharing the corridor's upper wall.
    y_lo, y_hi = 3.4 + t, 10.4
    p.box(8 - t, y_lo, 8, y_hi + t)
    p.box(17, y_lo, 17 + t, y_hi + t)
    p.box(8 - t, y_hi, 17 + t, y_hi + t)
    p.clear(11.9, 3.4, 13.1, 3.4 + t)  # the door
    # Office furniture.
    p.box(8.0, 9.6, 11.0, 10.4)  # cabinets along the back wall
    p.box(15.2, 4.5, 17.0, 5.1)  # desk against the right wall
    p.box(8.0, 5.0, 8.8, 6.6)  # desk against the left wall
    p.table(12.0, 7.0, 1.6, 0.9)
    p.chair(11.4, 7.45)
    p.chair(14.2, 7.45)
    p.chair(9.4, 5.8)
    p.chair(15.8, 5.8)
    p.disc(14.0, 9.3, 0.2)  # a pillar
    # Corridor clutter: a bin and a bench leg pair.
    p.box(4.0, 1.0, 4.4, 1.35)
    p.disc(20.0, 3.2, 0.05)
    ramps = (
        Ramp(5.5, 1.0, 6.5, 3.4, math.radians(8.0), 0.0),
        Ramp(6.5, 1.0, 7.5, 3.4, math.radians(8.0), math.pi),
    )
    return World(p.grid, resolution_m, 0.0, 0.0, ramps, Pose2D(2.0, 2.2, 0.0), "corridor-office")


def box_world(width_m: float, height_m: float, resolution_m: float = 0.05) -> World:
    """An empty rectangular room with one-cell walls on its border (for tests and demos)."""
    p = _Painter(width_m, height_m, resolution_m)
    p.grid[0, :] = p.grid[-1, :] = True
    p.grid[:, 0] = p.grid[:, -1] = True
    return World(p.grid, resolution_m, 0.0, 0.0, (), Pose2D(width_m / 2, height_m / 2, 0.0), "box")


def world_from_image(
    path: Path,
    resolution_m: float,
    origin_x_m: float = 0.0,
    origin_y_m: float = 0.0,
    occupied_below: int = 100,
    start_pose: Pose2D | None = None,
) -> World:
    """A world from a PGM/PNG occupancy image (dark = occupied, ROS map_server convention).

    The image's top row is the highest y, so it is flipped into row 0 = lowest y. Pixels
    darker than ``occupied_below`` (0..255) are walls; unknown grey counts as free.
    """
    from PIL import Image

    with Image.open(path) as img:
        grey = np.asarray(img.convert("L"), dtype=np.uint8)
    occupied = np.ascontiguousarray(np.flipud(grey < occupied_below))
    if start_pose is None:
        start_pose = _free_start(occupied, resolution_m, origin_x_m, origin_y_m)
    return World(occupied, resolution_m, origin_x_m, origin_y_m, (), start_pose, path.stem)


def world_from_map(path: Path, resolution_m: float = 0.05) -> World:
    """A world from any map ``amr-console`` writes (``mapping.mapfiles.load_map``): a
    map_server YAML (or its image with the YAML beside it) or an npz. Cells with p > 0.5
    are walls; unknown cells are free, but the robot starts in a known-free cell.

    A plain PGM/PNG without a YAML is read by ``world_from_image`` at ``resolution_m``.

    Raises:
        mapping.mapfiles.MapFileError: an unreadable or malformed map.
    """
    from mapping import mapfiles

    has_yaml = path.suffix.lower() in (".yaml", ".yml", ".npz") or any(
        path.with_suffix(ext).is_file() for ext in (".yaml", ".yml")
    )
    if not has_yaml:
        return world_from_image(path, resolution_m)
    grid = mapfiles.load_map(path)
    occ = grid.occupancy()
    walls = np.ascontiguousarray(occ > 50)
    start = _free_start(walls | (occ < 0), grid.resolution_m, grid.origin_x_m, grid.origin_y_m)
    return World(walls, grid.resolution_m, grid.origin_x_m, grid.origin_y_m, (), start, path.stem)


def _free_start(occupied: BoolArray, res: float, ox: float, oy: float) -> Pose2D:
    """The centre of the free cell farthest from any blocked cell (chessboard metric),
    facing +x. Grows the blocked cells one at a time until nothing free is left; the last
    free cell wins.
    """
    grown = occupied.copy()
    grown[0, :] = grown[-1, :] = True
    grown[:, 0] = grown[:, -1] = True
    last = np.argwhere(~grown)
    if last.size == 0:
        raise ValueError("the map has no free cell to start in")
    while True:
        g = grown.copy()
        g[1:, :] |= grown[:-1, :]
        g[:-1, :] |= grown[1:, :]
        g[:, 1:] |= grown[:, :-1]
        g[:, :-1] |= grown[:, 1:]
        g[1:, 1:] |= grown[:-1, :-1]
        g[:-1, :-1] |= grown[1:, 1:]
        g[1:, :-1] |= grown[:-1, 1:]
        g[:-1, 1:] |= grown[1:, :-1]
        free = np.argwhere(~g)
        if free.size == 0:
            break
        last, grown = free, g
    row, col = (int(v) for v in last[len(last) // 2])
    return Pose2D(ox + (col + 0.5) * res, oy + (row + 0.5) * res, 0.0)


def office_floor_world(width_m: float, height_m: float, resolution_m: float, seed: int = 0) -> World:
    """A large floor for planner benchmarks: a lattice of 8 m x 6 m rooms with 0.15 m walls,
    a 1.2 m door at a random place in every inner wall, and random pillars (seeded)."""
    rng = np.random.default_rng(seed)
    p = _Painter(width_m, height_m, resolution_m)
    t = 0.15
    p.box(0, 0, width_m, t)
    p.box(0, height_m - t, width_m, height_m)
    p.box(0, 0, t, height_m)
    p.box(width_m - t, 0, width_m, height_m)
    room_w, room_h, door = 8.0, 6.0, 1.2
    xs = np.arange(room_w, width_m - 1.0, room_w)
    ys = np.arange(room_h, height_m - 1.0, room_h)
    for x in xs:
        p.box(float(x), 0, float(x) + t, height_m)
        for y0 in np.arange(0.0, height_m, room_h):
            d = float(y0 + rng.uniform(0.8, room_h - door - 0.8))
            p.clear(float(x), d, float(x) + t, d + door)
    for y in ys:
        p.box(0, float(y), width_m, float(y) + t)
        for x0 in np.arange(0.0, width_m, room_w):
            d = float(x0 + rng.uniform(0.8, room_w - door - 0.8))
            p.clear(d, float(y), d + door, float(y) + t)
    for _ in range(int(width_m * height_m / 40.0)):
        p.disc(float(rng.uniform(1, width_m - 1)), float(rng.uniform(1, height_m - 1)), 0.15)
    return World(p.grid, resolution_m, 0.0, 0.0, (), Pose2D(room_w / 2, room_h / 2, 0.0), "office-floor")
