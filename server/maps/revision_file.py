"""The map revisions' record and file form: ``Revision``, what one may hold (``check_new``),
its JSON, and the history document.

One JSON document holds the whole history: ``{"format": 1, "version", "undo", "redo",
"revisions": [Revision...]}``. It is written atomically (temporary file, fsync, rename)
after every change, so a crash leaves either the old or the new file, never a torn one.
Reading it (``read_history``): a file that cannot be read is moved aside
(``*.corrupt-<ns>``) and never overwritten; a readable file with some bad revisions keeps
the good ones and writes only the bad ones aside (``write_bad``, ``*.bad-<ns>``).

``DocumentText`` joins the file from each revision's cached JSON text: a revision only
changes when it is undone, redone, reverted or restored, so a change encodes one revision
instead of the whole history (``json.dumps`` of a full history took ~50 ms, holding the GIL
and stalling the control thread).
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from server.errors import RevisionError
from server.maps.revision_shapes import (
    Bounds,
    Rect,
    Shape,
    paint_cost_m2,
    shape_from_json,
    shape_to_json,
    union_bounds,
)

FILE_FORMAT = 1
_SEP = (",", ":")

# What one revision may hold (the history's totals: server.maps.revisions).
MAX_SHAPES_PER_REVISION = 256
#: Rasterisation cost (``paint_cost_m2``: the area painting visits) of one revision. At 5 cm
#: cells 1 m² is 400 cells: one revision paints at most 16 M cells (~0.2 s on the robot PC,
#: once, on a worker thread).
MAX_REVISION_COST_M2 = 40_000.0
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


def shape_points(shape: Shape) -> int:
    """Points a shape stores (stroke vertices, rectangle corners): the history's size unit."""
    return 2 if isinstance(shape, Rect) else len(shape.points_m)


def check_new(author: str, shapes: Sequence[Shape], note: str) -> tuple[str, int, float]:
    """Validate a new revision's parts; returns (the stripped author, its points, its
    rasterisation cost in m²). Raises ``RevisionError`` naming the broken rule."""
    if not shapes or len(shapes) > MAX_SHAPES_PER_REVISION:
        raise RevisionError(f"a revision needs 1..{MAX_SHAPES_PER_REVISION} shapes")
    author = author.strip()
    if not author or len(author) > MAX_AUTHOR_LEN:
        raise RevisionError(f"author must be 1..{MAX_AUTHOR_LEN} characters")
    if len(note) > MAX_NOTE_LEN:
        raise RevisionError(f"note must be at most {MAX_NOTE_LEN} characters")
    cost = sum(paint_cost_m2(s) for s in shapes)
    if cost > MAX_REVISION_COST_M2:
        raise RevisionError(
            f"the revision paints {cost:.0f} m² (strokes count each segment's box); "
            f"the limit is {MAX_REVISION_COST_M2:.0f} m²: use fewer points or a smaller radius"
        )
    return author, sum(shape_points(s) for s in shapes), cost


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


def revision_from_json(d: Any) -> Revision:
    """A stored revision (raises ``RevisionError`` naming what is wrong)."""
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


class DocumentText:
    """Builds the file's text from per-revision cached JSON (see the module docstring)."""

    def __init__(self) -> None:
        self._json: dict[int, tuple[Revision, str]] = {}

    def text(self, revisions: list[Revision], version: int, undo: list[int], redo: list[int]) -> str:
        """The same bytes as ``json.dumps`` of the whole document with ``separators=(",", ":")``."""
        texts: list[str] = []
        cache: dict[int, tuple[Revision, str]] = {}
        for r in revisions:
            hit = self._json.get(r.id)
            if hit is not None and hit[0] is r:
                text = hit[1]
            else:
                text = json.dumps(revision_to_json(r), separators=_SEP)
            cache[r.id] = (r, text)
            texts.append(text)
        self._json = cache
        head = json.dumps(
            {"format": FILE_FORMAT, "version": version, "undo": undo, "redo": redo}, separators=_SEP
        )
        return head[:-1] + ',"revisions":[' + ",".join(texts) + "]}"


@dataclass
class History:
    """What ``read_history`` found: the good revisions (ids increasing), the undo and redo
    stacks (ids of those revisions), the version, and the entries it could not use."""

    revisions: list[Revision] = field(default_factory=list)
    undo: list[int] = field(default_factory=list)
    redo: list[int] = field(default_factory=list)
    version: int = 0
    bad: list[tuple[Any, str]] = field(default_factory=list)
    #: Why the whole file was unusable (it was moved aside), else None.
    error: str | None = None


def read_history(path: Path) -> History:
    """The history stored in ``path`` (an empty one when there is no file).

    An unreadable file is moved aside as ``<name>.corrupt-<ns>`` and ``History.error`` says
    why; bad entries of a readable file are left out and listed in ``History.bad``."""
    if not path.exists():
        return History()
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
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
        aside = path.with_name(f"{path.name}.corrupt-{time.time_ns()}")
        os.replace(path, aside)
        return History(error=f"could not read {path} ({exc}); moved it to {aside}")
    out = History(version=version)
    for entry in entries:
        try:
            rev = revision_from_json(entry)
            if out.revisions and rev.id <= out.revisions[-1].id:
                raise RevisionError(f"revision id {rev.id} is not above the one before it")
        except (RevisionError, ValueError, TypeError) as exc:
            out.bad.append((entry, str(exc)[:200]))
            continue
        out.revisions.append(rev)
    ids = {r.id for r in out.revisions}
    out.undo = [i for i in undo_raw if i in ids]
    out.redo = [i for i in redo_raw if i in ids]
    return out


def write_bad(path: Path, bad: list[tuple[Any, str]]) -> Path:
    """Write the unusable entries beside ``path`` (``<name>.bad-<ns>``); returns that file."""
    aside = path.with_name(f"{path.name}.bad-{time.time_ns()}")
    doc = {"format": FILE_FORMAT, "bad": [{"entry": e, "error": why} for e, why in bad]}
    aside.write_text(json.dumps(doc), encoding="utf-8")
    return aside
