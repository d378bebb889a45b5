"""Telling hand-edited cells from sensed ones, in the 2D map and the 3D view.

* ``GET /api/map/edits``: the cells an active map revision sets by hand, as row spans
  ``[row, col0, col1)`` of the current grid (row 0 = lowest y) with its geometry, so the
  console can tint them in the 2D map (``web/js/mapview.js``) in the colours of
  ``server.maps.palette``.
* ``GET /api/view3d`` / ``PUT /api/view3d``: whether the 3D view tints them. The 3D view is
  one scene every viewer shares, so this is one switch for all of them (any logged-in user
  may flip it: it changes what is drawn, nothing on the robot).
"""

from __future__ import annotations

from typing import Annotated

import numpy as np
import numpy.typing as npt
from fastapi import APIRouter, Depends, HTTPException, Request, status
from pydantic import BaseModel, ConfigDict, StrictBool

from server.app_state import get_state
from server.http.auth import Principal, check_origin, require_user
from server.http.pool import PoolBusyError

router = APIRouter(prefix="/api", tags=["map"])
UserDep = Annotated[Principal, Depends(require_user)]

#: More spans than this is not a hand edit a browser should tint cell by cell.
MAX_SPANS = 200_000


class EditsOut(BaseModel):
    map_version: int
    width: int
    height: int
    resolution_m: float
    origin_x_m: float
    origin_y_m: float
    cells: int
    spans: list[tuple[int, int, int]]


class View3DIn(BaseModel):
    model_config = ConfigDict(extra="forbid")
    mark_edits: StrictBool


class View3DOut(BaseModel):
    available: bool
    mark_edits: bool


def edit_spans(mask: npt.NDArray[np.bool_]) -> list[tuple[int, int, int]]:
    """Runs of True in each row of ``mask``: ``(row, col0, col1)`` with col1 exclusive."""
    m = np.asarray(mask, dtype=np.int8)
    if m.ndim != 2:
        raise ValueError("the edit mask must be 2D")
    padded = np.zeros((m.shape[0], m.shape[1] + 2), dtype=np.int8)
    padded[:, 1:-1] = m
    steps = np.diff(padded, axis=1)
    rows_on, cols_on = np.nonzero(steps == 1)
    _, cols_off = np.nonzero(steps == -1)  # row-major order: pairs up with the starts
    return [(int(r), int(a), int(b)) for r, a, b in zip(rows_on, cols_on, cols_off, strict=True)]


@router.get("/map/edits", response_model=EditsOut, summary="Cells set by hand (map revisions)")
async def map_edits(request: Request, user: UserDep) -> EditsOut:
    del user
    state = get_state(request)
    stream = state.need_runtime().hub.stream
    info = stream.info()
    try:
        mask = await state.need_exports().run(stream.edited, True)
    except PoolBusyError as exc:
        raise HTTPException(
            status.HTTP_503_SERVICE_UNAVAILABLE, "map exports are busy; retry", headers={"Retry-After": "2"}
        ) from exc
    spans: list[tuple[int, int, int]] = []
    if mask is not None and mask.shape == (info.height, info.width):
        spans = edit_spans(mask)
    if len(spans) > MAX_SPANS:
        raise HTTPException(
            status.HTTP_422_UNPROCESSABLE_ENTITY, f"{len(spans)} edited spans; at most {MAX_SPANS} are marked"
        )
    return EditsOut(
        map_version=info.version,
        width=info.width,
        height=info.height,
        resolution_m=info.resolution_m,
        origin_x_m=info.origin_x_m,
        origin_y_m=info.origin_y_m,
        cells=sum(b - a for _, a, b in spans),
        spans=spans,
    )


@router.get("/view3d", response_model=View3DOut, summary="The 3D view's switches")
async def view3d_get(request: Request, user: UserDep) -> View3DOut:
    del user
    viz = get_state(request).viz
    return View3DOut(available=viz is not None, mark_edits=viz.mark_edits if viz is not None else False)


@router.put(
    "/view3d",
    response_model=View3DOut,
    dependencies=[Depends(check_origin)],
    summary="Tint hand-edited cells in the 3D view, or not (one switch for every viewer)",
)
async def view3d_put(body: View3DIn, request: Request, user: UserDep) -> View3DOut:
    del user
    viz = get_state(request).viz
    if viz is None:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, "the 3D view is off on this server")
    viz.set_mark_edits(body.mark_edits)
    return View3DOut(available=True, mark_edits=viz.mark_edits)
