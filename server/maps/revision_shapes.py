"""World-space edit shapes of map revisions: validation, JSON form and rasterization.

Each shape sets cells to a value: free, occupied or unknown (map edits, composited over the
live occupancy) or keep-out (an operator keep-out zone: painted on a layer of its own, never
into the map; ``Selection``).

A shape is a brush stroke (a polyline with a radius; a line is a two-point stroke) or an
axis-aligned rectangle, in the world frame, in metres. Shapes are rasterized onto any grid
(``rasterize``), so they stay put in the world when the grid grows and its origin moves.
Everything here is pure: no I/O, no clock.
"""

from __future__ import annotations

import enum
import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from server.errors import RevisionError
from server.maps.revision_kernel import paint_segments

Int8Grid = npt.NDArray[np.int8]
#: World-space bounds (x0_m, y0_m, x1_m, y1_m) with x0 <= x1 and y0 <= y1.
Bounds = tuple[float, float, float, float]

# Limits: shapes come from a browser, so everything they carry is bounded.
MAX_POINTS_PER_STROKE = 4096
MAX_RADIUS_M = 5.0
MAX_EXTENT_M = 200.0  # the largest side of any shape's bounding box
MAX_ABS_COORD_M = 10_000.0


class CellValue(enum.IntEnum):
    """What an edit sets a cell to: the grid's int8 occupancy encoding (-1, 0, 100), or
    ``KEEPOUT``, which is no occupancy: it marks an operator keep-out zone, painted on a
    layer of its own (``Selection.KEEPOUT``) and never into the map."""

    UNKNOWN = -1
    FREE = 0
    OCCUPIED = 100
    KEEPOUT = 101


VALUE_NAMES: dict[str, CellValue] = {
    "unknown": CellValue.UNKNOWN,
    "free": CellValue.FREE,
    "occupied": CellValue.OCCUPIED,
    "keep-out": CellValue.KEEPOUT,
}
_NAMES: dict[CellValue, str] = {v: k for k, v in VALUE_NAMES.items()}


class Selection(enum.Enum):
    """Which shapes a paint list holds: the map edits (free/occupied/unknown, composited
    over the occupancy) or the keep-out zones (their own layer)."""

    MAP = "map"
    KEEPOUT = "keepout"

    def holds(self, value: CellValue) -> bool:
        return (value is CellValue.KEEPOUT) == (self is Selection.KEEPOUT)

    def holds_any(self, shapes: Sequence[Shape]) -> bool:
        return any(self.holds(s.value) for s in shapes)


@dataclass(frozen=True, slots=True)
class Stroke:
    """A brush stroke or a line: every cell whose centre lies within ``radius_m`` of the
    polyline through ``points_m`` (world frame, metres), and always the cell under each
    point, so a brush narrower than a cell still paints. A line is a two-point stroke."""

    points_m: tuple[tuple[float, float], ...]
    radius_m: float
    value: CellValue
    # Derived once, as arrays: a stroke is painted again for every window it touches
    # (tiles, undo/redo repaints), and rebuilding them from the tuples in Python held the
    # GIL for a 1024-point stroke on every paint (py-spy --gil, the control bench).
    #: the points, n x 2
    points_array: npt.NDArray[np.float64] = field(init=False, repr=False, compare=False, hash=False)
    #: the segments, m x 4 (ax, ay, bx, by); one zero-length segment for a single point
    segments: npt.NDArray[np.float64] = field(init=False, repr=False, compare=False, hash=False)

    def __post_init__(self) -> None:
        pts = np.array(self.points_m, dtype=np.float64).reshape(-1, 2)
        seg = np.concatenate([pts[:-1], pts[1:]], axis=1) if len(pts) > 1 else np.tile(pts, 2)
        pts.flags.writeable = False
        seg.flags.writeable = False
        object.__setattr__(self, "points_array", pts)
        object.__setattr__(self, "segments", seg)

    def bounds(self) -> Bounds:
        pts, r = self.points_array, self.radius_m
        return (
            float(pts[:, 0].min()) - r,
            float(pts[:, 1].min()) - r,
            float(pts[:, 0].max()) + r,
            float(pts[:, 1].max()) + r,
        )


@dataclass(frozen=True, slots=True)
class Rect:
    """An axis-aligned rectangle in the world frame: every cell that overlaps it."""

    x0_m: float
    y0_m: float
    x1_m: float
    y1_m: float
    value: CellValue

    def bounds(self) -> Bounds:
        return (self.x0_m, self.y0_m, self.x1_m, self.y1_m)


Shape = Stroke | Rect


def union_bounds(bounds: Sequence[Bounds]) -> Bounds:
    """The smallest box holding every box in ``bounds`` (which must not be empty)."""
    return (
        min(b[0] for b in bounds),
        min(b[1] for b in bounds),
        max(b[2] for b in bounds),
        max(b[3] for b in bounds),
    )


# --- validation and JSON form -------------------------------------------------------------


def _coord(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise RevisionError(f"{what} must be a number")
    f = float(value)
    if not math.isfinite(f) or abs(f) > MAX_ABS_COORD_M:
        raise RevisionError(f"{what} must be finite and within ±{MAX_ABS_COORD_M:g} m")
    return f


def _check_extent(b: Bounds, what: str) -> None:
    if b[2] - b[0] > MAX_EXTENT_M or b[3] - b[1] > MAX_EXTENT_M:
        raise RevisionError(f"{what} is larger than {MAX_EXTENT_M:g} m across")


def make_stroke(points_m: Sequence[Sequence[float]], radius_m: float, value: CellValue) -> Stroke:
    """Validate and build a stroke (raises ``RevisionError`` naming the broken rule)."""
    if not 1 <= len(points_m) <= MAX_POINTS_PER_STROKE:
        raise RevisionError(f"a stroke needs 1..{MAX_POINTS_PER_STROKE} points")
    pts: list[tuple[float, float]] = []
    for i, p in enumerate(points_m):
        if len(p) != 2:
            raise RevisionError(f"point {i} must be [x_m, y_m]")
        pts.append((_coord(p[0], f"point {i} x"), _coord(p[1], f"point {i} y")))
    r = _coord(radius_m, "radius_m")
    if not 0.0 <= r <= MAX_RADIUS_M:
        raise RevisionError(f"radius_m must be within 0..{MAX_RADIUS_M:g}")
    stroke = Stroke(tuple(pts), r, CellValue(value))
    _check_extent(stroke.bounds(), "the stroke")
    return stroke


def make_rect(x0_m: float, y0_m: float, x1_m: float, y1_m: float, value: CellValue) -> Rect:
    """Validate and build a rectangle; the corners may come in any order."""
    xa, xb = sorted((_coord(x0_m, "x0_m"), _coord(x1_m, "x1_m")))
    ya, yb = sorted((_coord(y0_m, "y0_m"), _coord(y1_m, "y1_m")))
    rect = Rect(xa, ya, xb, yb, CellValue(value))
    _check_extent(rect.bounds(), "the rectangle")
    return rect


def shape_from_json(d: Any) -> Shape:
    """Parse one shape from its JSON form (see docs/revisions-api.md)."""
    if not isinstance(d, dict):
        raise RevisionError("a shape must be an object")
    value_name = d.get("value")
    if not isinstance(value_name, str) or value_name not in VALUE_NAMES:
        raise RevisionError("shape value must be one of free, occupied, unknown, keep-out")
    value = VALUE_NAMES[value_name]
    kind = d.get("kind")
    if kind == "brush":
        points = d.get("points_m")
        if not isinstance(points, list) or not all(isinstance(p, list | tuple) for p in points):
            raise RevisionError("brush points_m must be a list of [x_m, y_m]")
        return make_stroke(points, d.get("radius_m"), value)  # type: ignore[arg-type]
    if kind == "line":
        p0, p1 = d.get("p0_m"), d.get("p1_m")
        if not isinstance(p0, list | tuple) or not isinstance(p1, list | tuple):
            raise RevisionError("line needs p0_m and p1_m as [x_m, y_m]")
        width = d.get("width_m", 0.0)
        if not _is_num(width):
            raise RevisionError("line width_m must be a number")
        return make_stroke([p0, p1], float(width) / 2.0, value)
    if kind == "rect":
        return make_rect(d.get("x0_m"), d.get("y0_m"), d.get("x1_m"), d.get("y1_m"), value)  # type: ignore[arg-type]
    raise RevisionError("shape kind must be one of brush, line, rect")


def _is_num(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _value_name(v: CellValue) -> str:
    return _NAMES[v]


def shape_to_json(s: Shape) -> dict[str, Any]:
    """The JSON form of a shape (strokes are stored as brush strokes)."""
    if isinstance(s, Rect):
        return {
            "kind": "rect",
            "x0_m": s.x0_m,
            "y0_m": s.y0_m,
            "x1_m": s.x1_m,
            "y1_m": s.y1_m,
            "value": _value_name(s.value),
        }
    return {
        "kind": "brush",
        "points_m": [list(p) for p in s.points_m],
        "radius_m": s.radius_m,
        "value": _value_name(s.value),
    }


class PaintLayer(Protocol):
    """What ``rasterize`` paints: anything with an ``active`` flag and ``shapes``."""

    @property
    def active(self) -> bool: ...

    @property
    def shapes(self) -> tuple[Shape, ...]: ...


# --- rasterization ------------------------------------------------------------------------


def _cell_window(
    b: Bounds, origin_x_m: float, origin_y_m: float, res: float, w: int, h: int, col0: int = 0, row0: int = 0
) -> tuple[int, int, int, int] | None:
    """Grid cells (c0, r0, c1, r1), half-open, that box ``b`` may touch, within the w x h
    window whose first cell is grid cell (``col0``, ``row0``)."""
    c0 = max(col0, math.floor((b[0] - origin_x_m) / res))
    r0 = max(row0, math.floor((b[1] - origin_y_m) / res))
    c1 = min(col0 + w, math.floor((b[2] - origin_x_m) / res) + 1)
    r1 = min(row0 + h, math.floor((b[3] - origin_y_m) / res) + 1)
    if c0 >= c1 or r0 >= r1:
        return None
    return c0, r0, c1, r1


def _segments(s: Stroke) -> list[tuple[tuple[float, float], tuple[float, float]]]:
    pts = s.points_m
    return list(itertools.pairwise(pts)) if len(pts) > 1 else [(pts[0], pts[0])]


def paint_cost_m2(shape: Shape) -> float:
    """The area (m²) rasterising ``shape`` visits: per segment of a stroke its own box grown
    by the radius, for a rectangle its area. Multiply by cells per m² for the cell count."""
    if isinstance(shape, Rect):
        return (shape.x1_m - shape.x0_m) * (shape.y1_m - shape.y0_m)
    d = 2.0 * shape.radius_m
    return sum((abs(bx - ax) + d) * (abs(by - ay) + d) for (ax, ay), (bx, by) in _segments(shape))


def _paint_stroke(out: Int8Grid, s: Stroke, ox: float, oy: float, res: float, col0: int, row0: int) -> None:
    # Each segment is drawn in its own window (its box grown by the radius), so a long
    # stroke costs the sum of its segments' areas, not segments x the whole stroke's box.
    # The loop is compiled and releases the GIL (``revision_kernel``): the control thread
    # must not wait on a long stroke.
    h, w = out.shape
    value = np.int8(s.value)
    paint_segments(
        out, s.segments, float(s.radius_m), float(ox), float(oy), float(res), int(col0), int(row0), int(value)
    )
    # The cell under each point, whatever the radius (floor as math.floor: the same cells).
    pts = s.points_array
    cols = np.floor((pts[:, 0] - ox) / res).astype(np.int64) - col0
    rows = np.floor((pts[:, 1] - oy) / res).astype(np.int64) - row0
    inside = (cols >= 0) & (cols < w) & (rows >= 0) & (rows < h)
    out[rows[inside], cols[inside]] = value


def _paint_rect(out: Int8Grid, s: Rect, ox: float, oy: float, res: float, col0: int, row0: int) -> None:
    h, w = out.shape
    # Cells overlapping the rectangle; a zero-size rectangle still takes its cell. Clip
    # after deciding the cell span, so a tile never sees a neighbour tile's cells.
    fc0 = math.floor((s.x0_m - ox) / res)
    fr0 = math.floor((s.y0_m - oy) / res)
    fc1 = max(math.ceil((s.x1_m - ox) / res), fc0 + 1)
    fr1 = max(math.ceil((s.y1_m - oy) / res), fr0 + 1)
    c0, r0 = max(0, fc0 - col0), max(0, fr0 - row0)
    c1, r1 = min(w, fc1 - col0), min(h, fr1 - row0)
    if c0 < c1 and r0 < r1:
        out[r0:r1, c0:c1] = np.int8(s.value)


class PaintList:
    """The shapes of the active layers in paint order (those ``select`` holds: map edits by
    default, or keep-outs), with their bounds as one array, so painting a small window (one
    map tile) skips the shapes that miss it without a Python loop over the whole history."""

    def __init__(self, layers: Sequence[PaintLayer], select: Selection = Selection.MAP) -> None:
        self.shapes: tuple[Shape, ...] = tuple(
            s for layer in layers if layer.active for s in layer.shapes if select.holds(s.value)
        )
        self.bounds = np.array([s.bounds() for s in self.shapes], dtype=np.float64).reshape(-1, 4)

    def __len__(self) -> int:
        return len(self.shapes)

    def paint(
        self,
        out: Int8Grid,
        origin_x_m: float,
        origin_y_m: float,
        resolution_m: float,
        col0: int = 0,
        row0: int = 0,
    ) -> None:
        """Paint onto ``out`` in place (see ``rasterize``). ``out`` may be a window of the
        grid whose origin is given, starting at grid cell (``col0``, ``row0``): cells are
        then decided in the grid's own coordinates, exactly as for the whole grid."""
        if resolution_m <= 0.0 or not math.isfinite(resolution_m):
            raise ValueError("resolution_m must be positive")
        if not self.shapes:
            return
        h, w = out.shape
        x0, y0 = origin_x_m + col0 * resolution_m, origin_y_m + row0 * resolution_m
        x1, y1 = x0 + w * resolution_m, y0 + h * resolution_m
        b = self.bounds
        hits = np.flatnonzero(
            (b[:, 2] >= x0 - resolution_m)
            & (b[:, 0] <= x1)
            & (b[:, 3] >= y0 - resolution_m)
            & (b[:, 1] <= y1)
        )
        for i in hits:
            s = self.shapes[i]
            if isinstance(s, Rect):
                _paint_rect(out, s, origin_x_m, origin_y_m, resolution_m, col0, row0)
            else:
                _paint_stroke(out, s, origin_x_m, origin_y_m, resolution_m, col0, row0)


def rasterize(
    out: Int8Grid, revisions: Sequence[PaintLayer], origin_x_m: float, origin_y_m: float, resolution_m: float
) -> None:
    """Paint the active revisions' map edits onto ``out`` in place, in order (keep-outs are
    not map edits: ``PaintList(revisions, Selection.KEEPOUT)`` paints those).

    ``out`` is row-major with row 0 the lowest y; its cell (0, 0)'s lower-left corner is at
    (``origin_x_m``, ``origin_y_m``) in the world frame.
    """
    PaintList(revisions).paint(out, origin_x_m, origin_y_m, resolution_m)
