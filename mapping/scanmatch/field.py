"""The matcher's own map: a smooth likelihood field of past laser hits.

Each cell holds ``exp(-d^2 / (2 sigma^2))`` where ``d`` is the distance from the cell
centre to the nearest hit inserted so far (cut off at ``3 sigma``). That is the
"likelihood field" of Thrun et al. and the lookup table of Olson's correlative matcher:
high on walls, falling smoothly to 0 a few centimetres away, so the score of a pose is a
sum of lookups and its gradient (bilinear interpolation) drives Gauss-Newton refinement.

The field is separate from the output occupancy grid on purpose: the matcher wants a
fixed fine resolution and a smooth profile, the output grid wants free-space evidence at
the resolution the operator chose. Cell (0, 0)'s lower-left corner sits at
``(origin_x_m, origin_y_m)``; row 0 is the lowest y, as in ``OccupancyGrid``.
The array grows in whole blocks when hits fall outside it.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from numba import njit

from mapping.types import FloatArray

F32Array = npt.NDArray[np.float32]

#: Extra room (metres) added on every side when the field grows.
_GROW_MARGIN_M = 10.0


@njit(cache=True, nogil=True)  # type: ignore[misc]
def _stamp(
    field: F32Array,
    ox: float,
    oy: float,
    res: float,
    xs: FloatArray,
    ys: FloatArray,
    sigma: float,
    weight: float,
) -> None:
    h, w = field.shape
    rad = math.ceil(3.0 * sigma / res)
    inv2s2 = 1.0 / (2.0 * sigma * sigma)
    for k in range(xs.shape[0]):
        # Position in cell units, with cell centres at integer + 0.5.
        fx = (xs[k] - ox) / res
        fy = (ys[k] - oy) / res
        c0 = math.floor(fx)
        r0 = math.floor(fy)
        for r in range(r0 - rad, r0 + rad + 1):
            if r < 0 or r >= h:
                continue
            dy = (r + 0.5 - fy) * res
            for c in range(c0 - rad, c0 + rad + 1):
                if c < 0 or c >= w:
                    continue
                dx = (c + 0.5 - fx) * res
                v = weight * math.exp(-(dx * dx + dy * dy) * inv2s2)
                if v > field[r, c]:
                    field[r, c] = v


class LikelihoodField:
    """A growable likelihood field at a fixed resolution.

    Args:
        resolution_m: cell size (the matcher's working resolution, e.g. 0.05 m).
        sigma_m: standard deviation of the hit profile; about one cell.
        size_m: initial side length of the square field, centred on ``centre``.
        centre: world (x, y) of the initial field's centre.
        max_cells: refuse to grow past this many cells (bad poses must not eat memory).
    """

    def __init__(
        self,
        resolution_m: float,
        sigma_m: float,
        size_m: float = 40.0,
        centre: tuple[float, float] = (0.0, 0.0),
        max_cells: int = 64_000_000,
    ) -> None:
        if resolution_m <= 0.0 or sigma_m <= 0.0 or size_m <= 0.0:
            raise ValueError("resolution_m, sigma_m and size_m must be positive")
        self.resolution_m = float(resolution_m)
        self.sigma_m = float(sigma_m)
        self.max_cells = int(max_cells)
        n = max(1, math.ceil(size_m / resolution_m))
        self.origin_x_m = centre[0] - 0.5 * n * resolution_m
        self.origin_y_m = centre[1] - 0.5 * n * resolution_m
        self.values: F32Array = np.zeros((n, n), dtype=np.float32)
        self.points_added = 0
        self.points_dropped = 0

    @property
    def width(self) -> int:
        return int(self.values.shape[1])

    @property
    def height(self) -> int:
        return int(self.values.shape[0])

    def _ensure_covers(self, xs: FloatArray, ys: FloatArray) -> bool:
        """Grow so that every point is inside with a margin; False if that is too large."""
        res = self.resolution_m
        pad = 4.0 * self.sigma_m
        x0, x1 = float(xs.min()) - pad, float(xs.max()) + pad
        y0, y1 = float(ys.min()) - pad, float(ys.max()) + pad
        ox, oy = self.origin_x_m, self.origin_y_m
        ex, ey = ox + self.width * res, oy + self.height * res
        if x0 >= ox and y0 >= oy and x1 <= ex and y1 <= ey:
            return True
        add_l = math.ceil((ox - x0 + _GROW_MARGIN_M) / res) if x0 < ox else 0
        add_b = math.ceil((oy - y0 + _GROW_MARGIN_M) / res) if y0 < oy else 0
        add_r = math.ceil((x1 - ex + _GROW_MARGIN_M) / res) if x1 > ex else 0
        add_t = math.ceil((y1 - ey + _GROW_MARGIN_M) / res) if y1 > ey else 0
        new_w = self.width + add_l + add_r
        new_h = self.height + add_b + add_t
        if new_w * new_h > self.max_cells:
            return False
        grown = np.zeros((new_h, new_w), dtype=np.float32)
        grown[add_b : add_b + self.height, add_l : add_l + self.width] = self.values
        self.values = grown
        self.origin_x_m = ox - add_l * res
        self.origin_y_m = oy - add_b * res
        return True

    def add_points(self, xs: FloatArray, ys: FloatArray, weight: float = 1.0) -> None:
        """Insert hits given in world metres (the field grows to hold them)."""
        if xs.shape != ys.shape:
            raise ValueError("xs and ys must have the same shape")
        finite = np.isfinite(xs) & np.isfinite(ys)
        xs = np.ascontiguousarray(xs[finite], dtype=np.float64)
        ys = np.ascontiguousarray(ys[finite], dtype=np.float64)
        self.points_dropped += int((~finite).sum())
        if xs.size == 0:
            return
        if not self._ensure_covers(xs, ys):
            self.points_dropped += int(xs.size)
            return
        _stamp(
            self.values,
            self.origin_x_m,
            self.origin_y_m,
            self.resolution_m,
            xs,
            ys,
            self.sigma_m,
            float(weight),
        )
        self.points_added += int(xs.size)

    def mean_value(self, xs: FloatArray, ys: FloatArray) -> float:
        """Mean field value at world points (nearest cell; outside the field counts 0)."""
        if xs.size == 0:
            return 0.0
        c = np.floor((xs - self.origin_x_m) / self.resolution_m).astype(np.int64)
        r = np.floor((ys - self.origin_y_m) / self.resolution_m).astype(np.int64)
        inside = (c >= 0) & (c < self.width) & (r >= 0) & (r < self.height)
        total = float(self.values[r[inside], c[inside]].sum())
        return total / xs.size

    def covered_fraction(self, xs: FloatArray, ys: FloatArray, min_value: float) -> float:
        """Share of world points whose cell holds at least ``min_value`` (outside: not)."""
        if xs.size == 0:
            return 0.0
        c = np.floor((xs - self.origin_x_m) / self.resolution_m).astype(np.int64)
        r = np.floor((ys - self.origin_y_m) / self.resolution_m).astype(np.int64)
        inside = (c >= 0) & (c < self.width) & (r >= 0) & (r < self.height)
        return float(np.count_nonzero(self.values[r[inside], c[inside]] >= min_value)) / xs.size
