"""``GridConfig``: size, resolution, inverse sensor model and growth of an ``OccupancyGrid``.

Validation errors are ``ValueError`` messages that start with the field name
(``resolution_m: must be a positive number, got -1``); ``mapping.config`` prefixes the
section.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal


def logit(p: float) -> float:
    """Log-odds of a probability in (0, 1)."""
    return math.log(p / (1.0 - p))


@dataclass(frozen=True, slots=True)
class GridConfig:
    """Size, resolution, inverse sensor model and growth policy of an ``OccupancyGrid``.

    ``origin_x_m``/``origin_y_m`` are the world position of cell (0, 0)'s lower-left corner;
    ``None`` centres the map on the world origin. ``growth="fixed"`` drops points outside the
    map (and counts them), like the paper; ``"grow"`` extends the map in whole tiles, up to
    ``max_cells`` cells in total.

    Sensor model: the defaults 0.7 / 0.4 are the common textbook pair. Measured on exp2
    (encoder dead reckoning, 0.05 m), ``p_hit = 0.9`` gives about twice the occupied wall
    cells (7795 against 4218) and visibly more continuous walls: with 0.7 a wall cell seen
    once is erased by two pass-throughs from a drifted pose. Set it per robot in the config.
    """

    width_cells: int = 480
    height_cells: int = 360
    resolution_m: float = 0.2
    origin_x_m: float | None = None
    origin_y_m: float | None = None
    p_init: float = 0.5
    p_hit: float = 0.7
    p_miss: float = 0.4
    distance_fade_m: float = 0.0
    p_clamp_min: float = 0.03
    p_clamp_max: float = 0.97
    growth: Literal["fixed", "grow"] = "fixed"
    tile_size: int = 64
    max_cells: int = 25_000_000

    def __post_init__(self) -> None:
        def need(ok: bool, key: str, why: str) -> None:
            if not ok:
                raise ValueError(f"{key}: {why}")

        need(self.width_cells >= 1, "width_cells", f"must be >= 1, got {self.width_cells}")
        need(self.height_cells >= 1, "height_cells", f"must be >= 1, got {self.height_cells}")
        need(
            math.isfinite(self.resolution_m) and self.resolution_m > 0,
            "resolution_m",
            f"must be a positive number, got {self.resolution_m}",
        )
        for key in ("origin_x_m", "origin_y_m"):
            value = getattr(self, key)
            need(value is None or math.isfinite(value), key, f"must be finite, got {value}")
        for key in ("p_init", "p_hit", "p_miss", "p_clamp_min", "p_clamp_max"):
            value = getattr(self, key)
            need(0.0 < value < 1.0, key, f"must be a probability in (0, 1), got {value}")
        need(self.p_hit > 0.5, "p_hit", f"a hit must raise the occupancy (> 0.5), got {self.p_hit}")
        need(self.p_miss < 0.5, "p_miss", f"a pass-through must lower it (< 0.5), got {self.p_miss}")
        need(
            self.p_clamp_min < self.p_init < self.p_clamp_max,
            "p_clamp_min",
            "clamp bounds must bracket p_init",
        )
        need(
            math.isfinite(self.distance_fade_m) and self.distance_fade_m >= 0,
            "distance_fade_m",
            f"must be >= 0 (0 = off), got {self.distance_fade_m}",
        )
        need(self.growth in ("fixed", "grow"), "growth", f"must be 'fixed' or 'grow', got {self.growth!r}")
        need(
            self.tile_size >= 1 and self.tile_size & (self.tile_size - 1) == 0,
            "tile_size",
            f"must be a power of two (the kernel shifts instead of dividing), got {self.tile_size}",
        )
        need(
            self.width_cells * self.height_cells <= self.max_cells,
            "max_cells",
            f"{self.width_cells} x {self.height_cells} exceeds max_cells={self.max_cells}",
        )

    def resolved_origin(self) -> tuple[float, float]:
        """Origin (lower-left corner of cell (0, 0)), centring the map when not given."""
        ox = self.origin_x_m if self.origin_x_m is not None else -0.5 * self.width_cells * self.resolution_m
        oy = self.origin_y_m if self.origin_y_m is not None else -0.5 * self.height_cells * self.resolution_m
        return ox, oy
