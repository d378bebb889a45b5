"""Hand-made map revisions: a layer of world-space edits on top of the live grid.

Operators set cells free, occupied or unknown with a brush stroke, a line or a rectangle,
or mark them keep-out (an operator keep-out zone for autonomy: a layer of its own,
``keepout_cells``, never composited into the map).
Each committed revision keeps its author and time and is stored as world-space shapes,
never as cells: the shapes are rasterized onto whatever grid is current when the map is
streamed or downloaded, so a grid that grows (its origin moves) does not shift the edits,
and live mapping never overwrites them because the overlay is applied after the grid.

History model: revisions are append-only. Each is ``active`` or ``reverted``. ``undo``
reverts the most recent change made through ``commit``/``redo`` (a stack), ``redo``
re-applies what ``undo`` took back, and ``revert(id)`` takes back any single revision
from the history list (``restore(id)`` brings it back). A new commit clears the redo
stack. Later active revisions paint over earlier ones.

Persistence: one JSON document, written atomically after every change
(``server.maps.revision_file``: the record, its JSON and the file; a file that cannot be
read is moved aside, never overwritten).

Thread safety: every public method may be called from any thread (the mapper thread calls
``overlay_region``); a lock guards the state and rasterization works on an immutable
snapshot.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np
import numpy.typing as npt

from server.atomic import atomic_write
from server.errors import RevisionConflict, RevisionError, RevisionNotFound
from server.maps.revision_file import (
    FILE_FORMAT,
    MAX_AUTHOR_LEN,
    MAX_NOTE_LEN,
    MAX_REVISION_COST_M2,
    MAX_SHAPES_PER_REVISION,
    DocumentText,
    Revision,
    check_new,
    read_history,
    revision_to_json,
    shape_points,
    write_bad,
)
from server.maps.revision_layer import Geometry, RevisionLayer
from server.maps.revision_shapes import (
    Bounds,
    CellValue,
    Int8Grid,
    PaintList,
    Selection,
    Shape,
    paint_cost_m2,
    union_bounds,
)

__all__ = [
    "FILE_FORMAT",
    "MAX_AUTHOR_LEN",
    "MAX_NOTE_LEN",
    "MAX_REVISION_COST_M2",
    "MAX_SHAPES_PER_REVISION",
    "Revision",
    "RevisionConflict",
    "RevisionError",
    "RevisionNotFound",
    "RevisionStore",
    "revision_to_json",
]

log = logging.getLogger(__name__)

# Limits on the history (one revision's: server.maps.revision_file; shapes':
# server.maps.revision_shapes).
MAX_REVISIONS = 5000
#: Points (stroke vertices, rectangle corners) over the whole history: every change rewrites
#: the file, so this bounds both its size (~40 bytes a point) and the cost of a commit.
MAX_TOTAL_POINTS = 500_000
#: Rasterisation cost (``paint_cost_m2``) of the whole history: a full rebuild of the layer
#: (a new map geometry) paints at most 160 M cells at 5 cm.
MAX_TOTAL_COST_M2 = 400_000.0


# --- the store ----------------------------------------------------------------------------


def _wall_clock_ns() -> int:
    return time.time_ns()


class RevisionStore:
    """The persistent list of map revisions (see the module docstring for the model).

    Args:
        path: the JSON file (created on the first change; its folder must exist).
        clock: wall-clock time in ns for revision stamps (history shows real dates).
        on_change: called after every change with the world bounds it touched, so the
            runtime can mark those tiles dirty and stream them. Called without the lock held.

    Raises:
        RevisionError: from every mutating method when the request breaks a rule
            (``RevisionNotFound``, ``RevisionConflict`` for the specific cases).
    """

    def __init__(
        self,
        path: Path,
        clock: Callable[[], int] = _wall_clock_ns,
        on_change: Callable[[Bounds], None] | None = None,
    ) -> None:
        self._path = Path(path)
        self._clock = clock
        self.on_change = on_change
        self._lock = threading.Lock()
        self._mutate = threading.Lock()  # one change at a time, painting included
        self.layer = RevisionLayer()
        self.keepout = RevisionLayer(Selection.KEEPOUT)
        self._revisions: list[Revision] = []
        self._undo: list[int] = []  # revision ids applied by commit/redo, newest last
        self._redo: list[int] = []
        self._version = 0
        self._paint: tuple[int, PaintList] | None = None  # cached for this version
        self._total_points = 0
        self._total_cost_m2 = 0.0
        self._rebuilding = False
        self._doc = DocumentText()
        self._active: dict[Selection, tuple[int, bool]] = {}  # (version, any active shape)
        self._unsaved: str | None = None
        self.load_error: str | None = None
        self._load()

    # -- reading

    @property
    def version(self) -> int:
        """Increases by one with every change (commit, undo, redo, revert, restore)."""
        return self._version

    @property
    def path(self) -> Path:
        return self._path

    def revisions(self) -> tuple[Revision, ...]:
        """All revisions, oldest first."""
        with self._lock:
            return tuple(self._revisions)

    def get(self, revision_id: int) -> Revision:
        with self._lock:
            return self._revisions[self._index(revision_id)]

    @property
    def can_undo(self) -> bool:
        return bool(self._undo)

    @property
    def can_redo(self) -> bool:
        return bool(self._redo)

    def overlay(self, occ: Int8Grid, origin_x_m: float, origin_y_m: float, resolution_m: float) -> Int8Grid:
        """Return a copy of ``occ`` (int8 [h, w], -1/0..100, row 0 = lowest y) with every
        active edit applied; ``occ`` itself is not modified."""
        out = np.array(occ, dtype=np.int8, copy=True)
        self._paint_list().paint(out, origin_x_m, origin_y_m, resolution_m)
        return out

    def overlay_region(
        self,
        occ_tile: Int8Grid,
        col0: int,
        row0: int,
        origin_x_m: float,
        origin_y_m: float,
        resolution_m: float,
    ) -> Int8Grid:
        """Like ``overlay`` for a tile whose first cell is (``col0``, ``row0``) of the grid
        whose origin is (``origin_x_m``, ``origin_y_m``). The result equals the same window
        cut out of ``overlay`` of the whole grid."""
        return self.overlay(
            occ_tile,
            origin_x_m + col0 * resolution_m,
            origin_y_m + row0 * resolution_m,
            resolution_m,
        )

    def layer_cells(self, geometry: Geometry, wait: bool = True) -> Int8Grid | None:
        """The revision layer (``server.maps.revision_layer``) for a grid geometry
        ``(origin_x_m, origin_y_m, resolution_m, width, height)``; None when there is no
        active edit (or, with ``wait=False``, while a first layer is still being painted)."""
        revisions, version = tuple(self._revisions), self._version
        if not self._any_active(Selection.MAP, version, revisions):
            self.layer.note_geometry(geometry)
            return None
        cells = self.layer.cells(geometry, version, revisions, wait)
        if cells is None and not wait:
            self._rebuild_in_background(geometry)
        return cells

    def _any_active(self, select: Selection, version: int, revisions: Sequence[Revision]) -> bool:
        """Whether an active revision has a shape of ``select``; worked out once per version
        (the stream and the planner ask often, and a walk over a full history holds the GIL
        for tens of ms)."""
        hit = self._active.get(select)
        if hit is None or hit[0] != version:
            hit = (version, any(r.active and select.holds_any(r.shapes) for r in revisions))
            self._active[select] = hit
        return hit[1]

    def keepout_cells(self, geometry: Geometry) -> npt.NDArray[np.bool_] | None:
        """The active keep-out zones on a grid geometry (True = keep out; row 0 = lowest y),
        or None when there is none. May paint the keep-out layer (a new geometry): call it
        off the event loop (the planner's thread, the export pool)."""
        revisions, version = tuple(self._revisions), self._version
        if not self._any_active(Selection.KEEPOUT, version, revisions):
            self.keepout.note_geometry(geometry)
            return None
        cells = self.keepout.cells(geometry, version, revisions, wait=True)
        return None if cells is None else cells == np.int8(CellValue.KEEPOUT)

    def _rebuild_in_background(self, geometry: Geometry) -> None:
        """The loop needed a layer only a full redraw gives: draw it on a thread, then tell
        the listeners every edited area changed so it is streamed again."""
        with self._lock:
            if self._rebuilding:
                return
            self._rebuilding = True

        def rebuild() -> None:
            try:
                self.layer_cells(geometry, wait=True)
            finally:
                self._rebuilding = False
            active = [r.bounds() for r in self.revisions() if r.active]
            if active:
                self._notify(union_bounds(active))

        threading.Thread(target=rebuild, name="revision-layer", daemon=True).start()

    def _paint_list(self) -> PaintList:
        with self._lock:
            if self._paint is None or self._paint[0] != self._version:
                self._paint = (self._version, PaintList(self._revisions))
            return self._paint[1]

    # -- changing

    def commit(self, author: str, shapes: Sequence[Shape], note: str = "") -> Revision:
        """Store a new active revision and return it."""
        author, points, cost = check_new(author, shapes, note)
        with self._mutate:
            with self._lock:
                if len(self._revisions) >= MAX_REVISIONS:
                    raise RevisionConflict(f"the history is full ({MAX_REVISIONS} revisions)")
                if self._total_points + points > MAX_TOTAL_POINTS:
                    raise RevisionConflict(f"the history is full ({MAX_TOTAL_POINTS} points in all)")
                if self._total_cost_m2 + cost > MAX_TOTAL_COST_M2:
                    raise RevisionConflict(f"the history is full ({MAX_TOTAL_COST_M2:.0f} m² painted in all)")
                next_id = self._revisions[-1].id + 1 if self._revisions else 1
                rev = Revision(next_id, author, self._clock(), tuple(shapes), note)
                self._revisions.append(rev)
                self._total_points += points
                self._total_cost_m2 += cost
                self._undo.append(rev.id)
                self._redo.clear()
                self._changed_locked()
                version, revisions = self._version, tuple(self._revisions)
            self._write_unsaved()  # outside the lock: readers on the event loop never wait for it
            for layer in (self.layer, self.keepout):
                if layer.select.holds_any(rev.shapes):
                    layer.paint_on_top(version, rev, revisions)
                else:
                    layer.advance(version)
        self._notify(rev.bounds())
        return rev

    def undo(self, user: str) -> Revision:
        """Take back the most recent commit/redo still in effect."""
        with self._mutate:
            with self._lock:
                while self._undo and not self._revisions[self._index(self._undo[-1])].active:
                    self._undo.pop()  # reverted from the history list meanwhile
                if not self._undo:
                    raise RevisionConflict("nothing to undo")
                rid = self._undo.pop()
                rev = self._set_active_locked(rid, False, user)
                self._redo.append(rid)
                self._changed_locked()
                version, revisions = self._version, tuple(self._revisions)
            self._write_unsaved()  # outside the lock: readers on the event loop never wait for it
            self._repaint(version, rev, revisions)
        self._notify(rev.bounds())
        return rev

    def redo(self, user: str) -> Revision:
        """Re-apply what the last ``undo`` took back."""
        with self._mutate:
            with self._lock:
                while self._redo and self._revisions[self._index(self._redo[-1])].active:
                    self._redo.pop()  # restored from the history list meanwhile
                if not self._redo:
                    raise RevisionConflict("nothing to redo")
                rid = self._redo.pop()
                rev = self._set_active_locked(rid, True, user)
                self._undo.append(rid)
                self._changed_locked()
                version, revisions = self._version, tuple(self._revisions)
            self._write_unsaved()  # outside the lock: readers on the event loop never wait for it
            self._repaint(version, rev, revisions)
        self._notify(rev.bounds())
        return rev

    def revert(self, revision_id: int, user: str) -> Revision:
        """Take back one revision from the history list."""
        with self._mutate:
            with self._lock:
                idx = self._index(revision_id)
                if not self._revisions[idx].active:
                    raise RevisionConflict(f"revision {revision_id} is already reverted")
                rev = self._set_active_locked(revision_id, False, user)
                self._changed_locked()
                version, revisions = self._version, tuple(self._revisions)
            self._write_unsaved()  # outside the lock: readers on the event loop never wait for it
            self._repaint(version, rev, revisions)
        self._notify(rev.bounds())
        return rev

    def restore(self, revision_id: int, user: str) -> Revision:
        """Bring back a reverted revision."""
        with self._mutate:
            with self._lock:
                idx = self._index(revision_id)
                if self._revisions[idx].active:
                    raise RevisionConflict(f"revision {revision_id} is active")
                rev = self._set_active_locked(revision_id, True, user)
                self._changed_locked()
                version, revisions = self._version, tuple(self._revisions)
            self._write_unsaved()  # outside the lock: readers on the event loop never wait for it
            self._repaint(version, rev, revisions)
        self._notify(rev.bounds())
        return rev

    # -- internals

    def _index(self, revision_id: int) -> int:
        # ids are strictly increasing, so bisect would do; histories are small.
        for i, r in enumerate(self._revisions):
            if r.id == revision_id:
                return i
        raise RevisionNotFound(f"no revision {revision_id}")

    def _set_active_locked(self, revision_id: int, active: bool, user: str) -> Revision:
        idx = self._index(revision_id)
        rev = self._revisions[idx]
        if active:
            rev = replace(rev, active=True)
        else:
            rev = replace(rev, active=False, reverted_by=user, reverted_ns=self._clock())
        self._revisions[idx] = rev
        return rev

    def _changed_locked(self) -> None:
        """The history changed: a new version, and its file text to write (``_write_unsaved``,
        after the lock is released; ``_mutate`` keeps the writes in order)."""
        self._version += 1
        self._unsaved = self._doc_text_locked()

    def _write_unsaved(self) -> None:
        text, self._unsaved = self._unsaved, None
        if text is not None:
            atomic_write(self._path, text, 0o644)

    def _repaint(self, version: int, rev: Revision, revisions: Sequence[Revision]) -> None:
        # A layer the revision has no shape on is unchanged by it (no walk over the history).
        for layer in (self.layer, self.keepout):
            if layer.select.holds_any(rev.shapes):
                layer.repaint(version, rev.bounds(), revisions)
            else:
                layer.advance(version)

    def _notify(self, bounds: Bounds) -> None:
        if self.on_change is not None:
            self.on_change(bounds)

    def _save_locked(self) -> None:
        atomic_write(self._path, self._doc_text_locked(), 0o644)

    def _doc_text_locked(self) -> str:
        return self._doc.text(self._revisions, self._version, self._undo, self._redo)

    def _load(self) -> None:
        found = read_history(self._path)
        if found.error is not None:
            self.load_error = found.error
            log.error("map revisions: %s", self.load_error)
            return
        self._revisions, self._version = found.revisions, found.version
        self._undo, self._redo = found.undo, found.redo
        self._total_points = sum(shape_points(s) for r in self._revisions for s in r.shapes)
        self._total_cost_m2 = sum(paint_cost_m2(s) for r in self._revisions for s in r.shapes)
        if found.bad:
            aside = write_bad(self._path, found.bad)
            self._version += 1  # the history changed: clients re-read it
            with self._lock:
                self._save_locked()
            self.load_error = (
                f"{len(found.bad)} unreadable revision(s) of {self._path} set aside in {aside}: "
                f"{found.bad[0][1]}"
            )
            log.error("map revisions: %s", self.load_error)
