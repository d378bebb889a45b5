"""Hand-made map revisions: a layer of world-space edits on top of the live grid.

Operators set cells free, occupied or unknown with a brush stroke, a line or a rectangle.
Each committed revision keeps its author and time and is stored as world-space shapes,
never as cells: the shapes are rasterized onto whatever grid is current when the map is
streamed or downloaded, so a grid that grows (its origin moves) does not shift the edits,
and live mapping never overwrites them because the overlay is applied after the grid.

History model: revisions are append-only. Each is ``active`` or ``reverted``. ``undo``
reverts the most recent change made through ``commit``/``redo`` (a stack), ``redo``
re-applies what ``undo`` took back, and ``revert(id)`` takes back any single revision
from the history list (``restore(id)`` brings it back). A new commit clears the redo
stack. Later active revisions paint over earlier ones.

Persistence: one JSON document, written atomically (temporary file, fsync, rename) after
every change, so a crash leaves either the old or the new file, never a torn one. A file
that cannot be read is moved aside (``*.corrupt-<ns>``) and never overwritten; a readable
file with some bad revisions keeps the good ones and writes only the bad ones aside
(``*.bad-<ns>``).

Thread safety: every public method may be called from any thread (the mapper thread calls
``overlay_region``); a lock guards the state and rasterization works on an immutable
snapshot.
"""

from __future__ import annotations

import json
import logging
import os
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from server.atomic import atomic_write
from server.errors import RevisionConflict, RevisionError, RevisionNotFound
from server.maps.revision_layer import Geometry, RevisionLayer
from server.maps.revision_shapes import (
    Bounds,
    Int8Grid,
    PaintList,
    Rect,
    Shape,
    paint_cost_m2,
    shape_from_json,
    shape_to_json,
    union_bounds,
)

__all__ = ["Revision", "RevisionConflict", "RevisionError", "RevisionNotFound", "RevisionStore"]

log = logging.getLogger(__name__)

FILE_FORMAT = 1
_SEP = (",", ":")

# Limits on the history (shape limits live in server.maps.revision_shapes).
MAX_SHAPES_PER_REVISION = 256
MAX_REVISIONS = 5000
#: Points (stroke vertices, rectangle corners) over the whole history: every change rewrites
#: the file, so this bounds both its size (~40 bytes a point) and the cost of a commit.
MAX_TOTAL_POINTS = 500_000
#: Rasterisation cost (``paint_cost_m2``: the area painting visits) of one revision and of
#: the whole history. At 5 cm cells 1 m² is 400 cells: one revision paints at most 16 M
#: cells (~0.2 s on the robot PC, once, on a worker thread) and a full rebuild of the layer
#: (a new map geometry) at most 160 M.
MAX_REVISION_COST_M2 = 40_000.0
MAX_TOTAL_COST_M2 = 400_000.0
MAX_AUTHOR_LEN = 64
MAX_NOTE_LEN = 200


@dataclass(frozen=True, slots=True)
class Revision:
    """One committed edit: shapes painted in order, with who made it and when (ns, wall)."""

    id: int
    author: str
    stamp_ns: int
    shapes: tuple[Shape, ...]
    note: str = ""
    active: bool = True
    #: Who took it back last and when (None while it was never reverted).
    reverted_by: str | None = None
    reverted_ns: int | None = None

    def bounds(self) -> Bounds:
        return union_bounds([s.bounds() for s in self.shapes])


def revision_to_json(r: Revision) -> dict[str, Any]:
    """The JSON form of a revision, as stored and as the API answers it."""
    return {
        "id": r.id,
        "author": r.author,
        "stamp_ns": r.stamp_ns,
        "note": r.note,
        "active": r.active,
        "reverted_by": r.reverted_by,
        "reverted_ns": r.reverted_ns,
        "bounds_m": list(r.bounds()),
        "shapes": [shape_to_json(s) for s in r.shapes],
    }


def _revision_from_json(d: Any) -> Revision:
    if not isinstance(d, dict):
        raise RevisionError("a stored revision must be an object")
    shapes = d.get("shapes")
    if not isinstance(shapes, list) or not shapes:
        raise RevisionError("a stored revision needs shapes")
    rid, stamp = d.get("id"), d.get("stamp_ns")
    if not isinstance(rid, int) or not isinstance(stamp, int):
        raise RevisionError("a stored revision needs integer id and stamp_ns")
    rev_by, rev_ns = d.get("reverted_by"), d.get("reverted_ns")
    return Revision(
        id=rid,
        author=str(d.get("author", "")),
        stamp_ns=stamp,
        shapes=tuple(shape_from_json(s) for s in shapes),
        note=str(d.get("note", "")),
        active=bool(d.get("active", True)),
        reverted_by=None if rev_by is None else str(rev_by),
        reverted_ns=rev_ns if isinstance(rev_ns, int) else None,
    )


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
        self._revisions: list[Revision] = []
        self._undo: list[int] = []  # revision ids applied by commit/redo, newest last
        self._redo: list[int] = []
        self._version = 0
        self._paint: tuple[int, PaintList] | None = None  # cached for this version
        self._total_points = 0
        self._total_cost_m2 = 0.0
        self._rebuilding = False
        # Each revision's JSON text, encoded once (a revision only changes when it is undone,
        # redone, reverted or restored): the file is then joined from these in about a
        # millisecond. Encoding the whole history on every change took ~50 ms for a full one,
        # inside json.dumps, which holds the GIL all along and so stalled the control thread.
        self._json: dict[int, tuple[Revision, str]] = {}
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
        if not any(r.active for r in revisions):
            self.layer.note_geometry(geometry)
            return None
        cells = self.layer.cells(geometry, version, revisions, wait)
        if cells is None and not wait:
            self._rebuild_in_background(geometry)
        return cells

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
        if not shapes or len(shapes) > MAX_SHAPES_PER_REVISION:
            raise RevisionError(f"a revision needs 1..{MAX_SHAPES_PER_REVISION} shapes")
        author = author.strip()
        if not author or len(author) > MAX_AUTHOR_LEN:
            raise RevisionError(f"author must be 1..{MAX_AUTHOR_LEN} characters")
        if len(note) > MAX_NOTE_LEN:
            raise RevisionError(f"note must be at most {MAX_NOTE_LEN} characters")
        points = sum(_points(s) for s in shapes)
        cost = sum(paint_cost_m2(s) for s in shapes)
        if cost > MAX_REVISION_COST_M2:
            raise RevisionError(
                f"the revision paints {cost:.0f} m² (strokes count each segment's box); "
                f"the limit is {MAX_REVISION_COST_M2:.0f} m²: use fewer points or a smaller radius"
            )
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
            self.layer.paint_on_top(version, rev, revisions)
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
            self.layer.repaint(version, rev.bounds(), revisions)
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
            self.layer.repaint(version, rev.bounds(), revisions)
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
            self.layer.repaint(version, rev.bounds(), revisions)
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
            self.layer.repaint(version, rev.bounds(), revisions)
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

    def _notify(self, bounds: Bounds) -> None:
        if self.on_change is not None:
            self.on_change(bounds)

    def _save_locked(self) -> None:
        atomic_write(self._path, self._doc_text_locked(), 0o644)

    def _doc_text_locked(self) -> str:
        """The file's text: the same bytes as ``json.dumps`` of the whole document with
        ``separators=(",", ":")``, joined from each revision's cached text."""
        texts: list[str] = []
        cache: dict[int, tuple[Revision, str]] = {}
        for r in self._revisions:
            hit = self._json.get(r.id)
            text = (
                hit[1]
                if hit is not None and hit[0] is r
                else json.dumps(revision_to_json(r), separators=_SEP)
            )
            cache[r.id] = (r, text)
            texts.append(text)
        self._json = cache
        head = json.dumps(
            {"format": FILE_FORMAT, "version": self._version, "undo": self._undo, "redo": self._redo},
            separators=_SEP,
        )
        return head[:-1] + ',"revisions":[' + ",".join(texts) + "]}"

    def _load(self) -> None:
        if not self._path.exists():
            return
        try:
            doc = json.loads(self._path.read_text(encoding="utf-8"))
            if not isinstance(doc, dict) or doc.get("format") != FILE_FORMAT:
                raise RevisionError(f"not a revisions file of format {FILE_FORMAT}")
            entries = doc.get("revisions", [])
            if not isinstance(entries, list):
                raise RevisionError("revisions must be a list")
            version = doc.get("version", 0)
            if not isinstance(version, int):
                raise RevisionError("version must be an integer")
            undo_raw, redo_raw = doc.get("undo", []), doc.get("redo", [])
            if not isinstance(undo_raw, list) or not isinstance(redo_raw, list):
                raise RevisionError("undo and redo must be lists")
        except (OSError, ValueError, TypeError, KeyError) as exc:
            aside = self._path.with_name(f"{self._path.name}.corrupt-{time.time_ns()}")
            os.replace(self._path, aside)
            self.load_error = f"could not read {self._path} ({exc}); moved it to {aside}"
            log.error("map revisions: %s", self.load_error)
            return
        revisions: list[Revision] = []
        bad: list[tuple[Any, str]] = []
        for entry in entries:
            try:
                rev = _revision_from_json(entry)
                if revisions and rev.id <= revisions[-1].id:
                    raise RevisionError(f"revision id {rev.id} is not above the one before it")
            except (RevisionError, ValueError, TypeError) as exc:
                bad.append((entry, str(exc)[:200]))
                continue
            revisions.append(rev)
        ids = {r.id for r in revisions}
        self._undo = [i for i in undo_raw if i in ids]
        self._redo = [i for i in redo_raw if i in ids]
        self._revisions, self._version = revisions, version
        self._total_points = sum(_points(s) for r in revisions for s in r.shapes)
        self._total_cost_m2 = sum(paint_cost_m2(s) for r in revisions for s in r.shapes)
        if bad:
            self._set_aside(bad)

    def _set_aside(self, bad: list[tuple[Any, str]]) -> None:
        """Keep the good entries; write the bad ones beside the file, then rewrite it."""
        aside = self._path.with_name(f"{self._path.name}.bad-{time.time_ns()}")
        doc = {"format": FILE_FORMAT, "bad": [{"entry": e, "error": why} for e, why in bad]}
        aside.write_text(json.dumps(doc), encoding="utf-8")
        self._version += 1  # the history changed: clients re-read it
        with self._lock:
            self._save_locked()
        self.load_error = (
            f"{len(bad)} unreadable revision(s) of {self._path} set aside in {aside}: {bad[0][1]}"
        )
        log.error("map revisions: %s", self.load_error)


def _points(shape: Shape) -> int:
    return 2 if isinstance(shape, Rect) else len(shape.points_m)
