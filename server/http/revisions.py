"""HTTP API of the map revisions under ``/api/revisions`` (docs/revisions-api.md).

The store is ``get_state(request).revisions`` (``server.app_state``; a ``server.maps.revisions.RevisionStore``
owned by the app's lifespan). Reading needs a session; changing needs an operator and an
allowed Origin. Every refusal is a 4xx whose ``detail`` names the reason.

Every change runs on a worker thread: it writes the JSON file (fsync included) and paints
the change into the revision layer (``server.maps.revision_layer``), which may take a
while for a large stroke. The store's ``on_change`` callback is then called on that
thread; the app hands it over to the event loop (``call_soon_threadsafe``).
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Coroutine
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, HTTPException, Request, Response, status
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from fastapi.routing import APIRoute
from pydantic import BaseModel, ConfigDict, Field

from server.errors import RevisionError
from server.http.auth import Principal, check_origin, require_operator, require_user
from server.maps.revision_shapes import MAX_POINTS_PER_STROKE, MAX_RADIUS_M, shape_from_json
from server.maps.revisions import (
    MAX_NOTE_LEN,
    MAX_SHAPES_PER_REVISION,
    Revision,
    RevisionConflict,
    RevisionNotFound,
    RevisionStore,
    revision_to_json,
)


def _safe_error(e: Any) -> dict[str, Any]:
    return {"loc": list(e.get("loc", ())), "msg": str(e.get("msg", "")), "type": str(e.get("type", ""))}


class _SafeValidationRoute(APIRoute):
    """Answers a body that fails validation with 422 and only ``loc``/``msg``/``type``.

    FastAPI's default handler echoes the offending input, and an input such as ``NaN``
    (which Python's JSON parser accepts) then cannot be rendered: a 500 instead of a 422.
    """

    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        handler = super().get_route_handler()

        async def guarded(request: Request) -> Response:
            try:
                return await handler(request)
            except RequestValidationError as exc:
                detail = [_safe_error(e) for e in exc.errors()]
                return JSONResponse({"detail": detail}, status_code=status.HTTP_422_UNPROCESSABLE_CONTENT)

        return guarded


router = APIRouter(prefix="/api/revisions", tags=["revisions"], route_class=_SafeValidationRoute)

CellValueName = Literal["free", "occupied", "unknown", "keep-out"]
Coord = Annotated[float, Field(allow_inf_nan=False, ge=-10_000.0, le=10_000.0)]
Point = tuple[Coord, Coord]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=False)


class BrushShape(_Strict):
    """Cells within ``radius_m`` of the polyline (and the cell under each point)."""

    kind: Literal["brush"]
    value: CellValueName
    points_m: Annotated[list[Point], Field(min_length=1, max_length=MAX_POINTS_PER_STROKE)]
    radius_m: Annotated[float, Field(ge=0.0, le=MAX_RADIUS_M, allow_inf_nan=False)]


class LineShape(_Strict):
    """Cells within ``width_m / 2`` of the segment (at least the cells it passes through)."""

    kind: Literal["line"]
    value: CellValueName
    p0_m: Point
    p1_m: Point
    width_m: Annotated[float, Field(ge=0.0, le=2 * MAX_RADIUS_M, allow_inf_nan=False)] = 0.0


class RectShape(_Strict):
    """Cells overlapping the axis-aligned rectangle with these corners (any order)."""

    kind: Literal["rect"]
    value: CellValueName
    x0_m: Coord
    y0_m: Coord
    x1_m: Coord
    y1_m: Coord


ShapeIn = Annotated[BrushShape | LineShape | RectShape, Field(discriminator="kind")]


class RevisionIn(_Strict):
    shapes: Annotated[list[ShapeIn], Field(min_length=1, max_length=MAX_SHAPES_PER_REVISION)]
    note: Annotated[str, Field(max_length=MAX_NOTE_LEN)] = ""


class ShapeOut(BaseModel):
    kind: Literal["brush", "rect"]
    value: CellValueName
    points_m: list[tuple[float, float]] | None = None
    radius_m: float | None = None
    x0_m: float | None = None
    y0_m: float | None = None
    x1_m: float | None = None
    y1_m: float | None = None


class RevisionOut(BaseModel):
    id: int
    author: str
    stamp_ns: int
    note: str
    active: bool
    reverted_by: str | None
    reverted_ns: int | None
    bounds_m: tuple[float, float, float, float]
    shapes: list[ShapeOut]


class RevisionList(BaseModel):
    version: int
    can_undo: bool
    can_redo: bool
    revisions: list[RevisionOut]


class RevisionChange(BaseModel):
    """The revision a change touched, and the store's state after it."""

    version: int
    can_undo: bool
    can_redo: bool
    revision: RevisionOut


def _store(request: Request) -> RevisionStore:
    from server.app_state import get_state

    return get_state(request).need_revisions()


def _out(r: Revision) -> RevisionOut:
    return RevisionOut.model_validate(revision_to_json(r))


def _change(store: RevisionStore, r: Revision) -> RevisionChange:
    return RevisionChange(
        version=store.version, can_undo=store.can_undo, can_redo=store.can_redo, revision=_out(r)
    )


async def _history_step(store: RevisionStore, step: Callable[[], Revision]) -> RevisionChange:
    """Run one change on a worker thread (it repaints the revision layer and stores the
    file) and answer with the store's new state, built there too: a revision's shapes can be
    thousands of points (4xx on refusal)."""
    try:
        return await asyncio.to_thread(lambda: _change(store, step()))
    except RevisionError as exc:
        raise _refusal(exc) from exc


def _refusal(exc: RevisionError) -> HTTPException:
    if isinstance(exc, RevisionNotFound):
        return HTTPException(status.HTTP_404_NOT_FOUND, str(exc))
    if isinstance(exc, RevisionConflict):
        return HTTPException(status.HTTP_409_CONFLICT, str(exc))
    return HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, str(exc))


StoreDep = Annotated[RevisionStore, Depends(_store)]
UserDep = Annotated[Principal, Depends(require_user)]
OperatorDep = Annotated[Principal, Depends(require_operator)]
_changing = [Depends(check_origin)]


@router.get("", response_model=RevisionList, summary="List every revision, oldest first")
async def list_revisions(store: StoreDep, user: UserDep) -> RevisionList:
    del user
    return RevisionList(
        version=store.version,
        can_undo=store.can_undo,
        can_redo=store.can_redo,
        revisions=[_out(r) for r in store.revisions()],
    )


@router.get("/{revision_id}", response_model=RevisionOut, summary="One revision")
async def get_revision(revision_id: int, store: StoreDep, user: UserDep) -> RevisionOut:
    del user
    try:
        return _out(store.get(revision_id))
    except RevisionError as exc:
        raise _refusal(exc) from exc


@router.post(
    "",
    response_model=RevisionChange,
    status_code=status.HTTP_201_CREATED,
    dependencies=_changing,
    summary="Commit a revision (operators)",
)
async def commit_revision(body: RevisionIn, store: StoreDep, user: OperatorDep) -> RevisionChange:
    def commit() -> Revision:
        # Checking thousands of points is pure Python: on the worker too, not the loop.
        shapes = [shape_from_json(s.model_dump()) for s in body.shapes]
        return store.commit(user.username, shapes, body.note)

    return await _history_step(store, commit)


@router.post("/undo", response_model=RevisionChange, dependencies=_changing, summary="Undo (operators)")
async def undo_revision(store: StoreDep, user: OperatorDep) -> RevisionChange:
    return await _history_step(store, lambda: store.undo(user.username))


@router.post("/redo", response_model=RevisionChange, dependencies=_changing, summary="Redo (operators)")
async def redo_revision(store: StoreDep, user: OperatorDep) -> RevisionChange:
    return await _history_step(store, lambda: store.redo(user.username))


@router.post(
    "/{revision_id}/revert",
    response_model=RevisionChange,
    dependencies=_changing,
    summary="Take back one revision (operators)",
)
async def revert_revision(revision_id: int, store: StoreDep, user: OperatorDep) -> RevisionChange:
    return await _history_step(store, lambda: store.revert(revision_id, user.username))


@router.post(
    "/{revision_id}/restore",
    response_model=RevisionChange,
    dependencies=_changing,
    summary="Bring back a reverted revision (operators)",
)
async def restore_revision(revision_id: int, store: StoreDep, user: OperatorDep) -> RevisionChange:
    return await _history_step(store, lambda: store.restore(revision_id, user.username))
