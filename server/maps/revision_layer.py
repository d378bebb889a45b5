"""The revision layer: the active map revisions rasterised once onto one grid geometry.

Streaming a tile, a snapshot, a download or the 3D view then only composites the layer
over the live occupancy (``np.where``), instead of drawing every revision again.

The layer is an int8 array the size of the grid holding the value each edit sets (-1, 0,
100), or ``NO_EDIT`` where no active revision touches the cell. The store keeps a second
layer of the same kind for the keep-out zones (``Selection.KEEPOUT``), which never touches
the map. It is kept up to date
incrementally:

* a new revision on top of the history paints only its own shapes;
* undo, redo, revert and restore repaint the window of the revision that changed, from the
  active shapes that touch it (painting order is kept, so later revisions still win);
* a grid that grew in whole cells (same resolution, origin moved by whole cells) keeps its
  layer, shifted; any other geometry change rebuilds it once.

The work is bounded by the store's cost limits (``server.maps.revisions``): every shape's
rasterisation cost is counted when it is committed. Callers do the painting off the event
loop (the HTTP handlers run the store's mutations on a worker thread).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence

import numpy as np

from server.maps.revision_shapes import Bounds, Int8Grid, PaintLayer, PaintList, Selection

#: A cell no active revision sets.
NO_EDIT = np.int8(-2)
#: (origin_x_m, origin_y_m, resolution_m, width, height) of a grid.
Geometry = tuple[float, float, float, int, int]


def _shift(old: Geometry, new: Geometry) -> tuple[int, int] | None:
    """Whole-cell offset (dc, dr) of ``old``'s cell (0, 0) in ``new``, if the grids align."""
    if old[2] != new[2]:
        return None
    res = new[2]
    dc, dr = (old[0] - new[0]) / res, (old[1] - new[1]) / res
    if abs(dc - round(dc)) > 1e-6 or abs(dr - round(dr)) > 1e-6:
        return None
    return round(dc), round(dr)


class RevisionLayer:
    """The rasterised layer for one geometry; thread-safe (one lock around every change).

    ``select`` chooses the shapes it holds: the map edits (the default) or the keep-out
    zones (``Selection.KEEPOUT``: cells hold ``CellValue.KEEPOUT`` or ``NO_EDIT``)."""

    def __init__(self, select: Selection = Selection.MAP) -> None:
        self.select = select
        self._lock = threading.Lock()
        self._geometry: Geometry | None = None
        self._cells: Int8Grid | None = None
        self._version = -1
        self.rebuilds = 0
        self.cells_painted = 0

    @property
    def geometry(self) -> Geometry | None:
        return self._geometry

    def cells(
        self, geometry: Geometry, version: int, layers: Sequence[PaintLayer], wait: bool = True
    ) -> Int8Grid | None:
        """The layer for ``geometry`` at revisions ``version`` (rebuilt or shifted if needed).

        ``layers`` (the revisions, oldest first) is only used when a rebuild is needed. With
        ``wait=False`` (the event loop) nothing slow happens: a layer being painted, or one a
        change is about to paint, is returned as it is when it has this geometry (the change
        notifies its tiles afterwards, so they are streamed again with the finished layer);
        when only a full rebuild would do, None (``needs_rebuild`` tells).
        """
        if not self._lock.acquire(blocking=wait):
            cells = self._cells
            return cells if cells is not None and self._geometry == geometry else None
        try:
            if not wait and (self._cells is None or self._version != version):
                cells = self._cells
                return cells if cells is not None and self._geometry == geometry else None
            if self._cells is not None and self._geometry == geometry and self._version == version:
                return self._cells
            if self._cells is not None and self._geometry is not None and self._version == version:
                moved = _shift(self._geometry, geometry)
                if moved is not None:  # a grown grid: a copy, cheap enough for the loop
                    self._cells = self._shifted(self._cells, moved, geometry)
                    self._geometry = geometry
                    return self._cells
            if not wait:
                return None
            return self._rebuild_locked(geometry, version, layers)
        finally:
            self._lock.release()

    def _shifted(self, old: Int8Grid, moved: tuple[int, int], geometry: Geometry) -> Int8Grid:
        w, h = geometry[3], geometry[4]
        out = np.full((h, w), NO_EDIT, dtype=np.int8)
        dc, dr = moved
        oh, ow = old.shape
        c0, r0 = max(0, dc), max(0, dr)
        c1, r1 = min(w, dc + ow), min(h, dr + oh)
        if c0 < c1 and r0 < r1:
            out[r0:r1, c0:c1] = old[r0 - dr : r1 - dr, c0 - dc : c1 - dc]
        return out

    def _rebuild_locked(self, geometry: Geometry, version: int, layers: Sequence[PaintLayer]) -> Int8Grid:
        ox, oy, res, w, h = geometry
        cells = np.full((h, w), NO_EDIT, dtype=np.int8)
        PaintList(layers, self.select).paint(cells, ox, oy, res)
        self._cells, self._geometry, self._version = cells, geometry, version
        self.rebuilds += 1
        self.cells_painted += w * h
        return cells

    def note_geometry(self, geometry: Geometry) -> None:
        """The grid geometry in use (so a first change can paint for it)."""
        with self._lock:
            if self._cells is None:
                self._geometry = geometry

    def _out_of_step_locked(self, version: int, layers: Sequence[PaintLayer]) -> bool:
        """Rebuild (for the known geometry) when the layer missed changes; True if done."""
        if self._cells is not None and self._geometry is not None and self._version == version - 1:
            return False
        if self._geometry is None:
            self._cells, self._version = None, -1
        else:
            self._rebuild_locked(self._geometry, version, layers)
        return True

    def paint_on_top(self, version: int, layer: PaintLayer, layers: Sequence[PaintLayer]) -> None:
        """A new revision on top of the history (``version`` is the store's new version;
        ``layers`` all revisions, for a rebuild when the layer is out of step)."""
        with self._lock:
            if self._version == version or self._out_of_step_locked(version, layers):
                return
            assert self._cells is not None and self._geometry is not None
            ox, oy, res, _, _ = self._geometry
            PaintList([layer], self.select).paint(self._cells, ox, oy, res)
            self._version = version

    def advance(self, version: int) -> None:
        """A change that has no shape on this layer: it stays as it is, at ``version`` (if it
        was in step; else the next ``cells`` rebuilds it)."""
        with self._lock:
            if self._cells is not None and self._version == version - 1:
                self._version = version

    def repaint(self, version: int, bounds: Bounds, layers: Sequence[PaintLayer]) -> None:
        """Repaint the window ``bounds`` from ``layers`` (after undo/redo/revert/restore)."""
        with self._lock:
            if self._version == version or self._out_of_step_locked(version, layers):
                return
            assert self._cells is not None and self._geometry is not None
            ox, oy, res, w, h = self._geometry
            c0 = max(0, math.floor((bounds[0] - ox) / res) - 1)
            r0 = max(0, math.floor((bounds[1] - oy) / res) - 1)
            c1 = min(w, math.floor((bounds[2] - ox) / res) + 2)
            r1 = min(h, math.floor((bounds[3] - oy) / res) + 2)
            if c0 < c1 and r0 < r1:
                window = np.full((r1 - r0, c1 - c0), NO_EDIT, dtype=np.int8)
                PaintList(layers, self.select).paint(window, ox, oy, res, c0, r0)
                self._cells[r0:r1, c0:c1] = window
                self.cells_painted += window.size
            self._version = version


def composite(occ: Int8Grid, layer: Int8Grid) -> Int8Grid:
    """``occ`` with the layer's edits applied (a new array)."""
    return np.where(layer != NO_EDIT, layer, occ).astype(np.int8, copy=False)
