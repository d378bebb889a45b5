"""Map downloads and upload: ``/api/map.{pgm,yaml,png,zip,npz}``, ``/api/map/keepout.{pgm,yaml}``,
``POST /api/map``.

Downloads show the live map with the map revisions applied (what the console shows). The
operator keep-out zones (revisions of value ``keep-out``) are not in the map: they download
as a second PGM+YAML, a nav2 keepout mask on the map's geometry (``keepout.pgm``,
``keepout.yaml``; also inside ``map.zip``; docs/http-api.md gives the convention).
``POST /api/map`` (operators) replaces the live map with an uploaded PGM+YAML zip, so
mapping continues on a known map; anything else gets a 4xx naming the problem.

All the work (the composite, the PNG/PGM/zip/npz encoding, decoding an upload and painting
its revision layer) runs on the export pool (``AppState.exports``, a
``server.http.pool.BoundedPool``: one worker, a few waiting; 503 beyond), never on the
event loop. Limits: an upload is at most ``MAX_UPLOAD_BYTES`` and its image at most
``MAX_MAP_CELLS`` cells, checked from the image header before decoding (memory budget
while decoding: about 40 bytes per cell, so ~170 MB at the limit; docs/http-api.md).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Annotated, Any, TypeVar

import numpy as np
from fastapi import APIRouter, Depends, File, HTTPException, Request, Response, UploadFile, status
from pydantic import BaseModel

from mapping import mapfiles
from mapping.grid import OccupancyGrid
from mapping.planning.keepout import KeepoutMask
from server.app_state import get_state
from server.control.runtime import RobotRuntime
from server.http.auth import Principal, check_origin, require_operator, require_user
from server.http.pool import BoundedPool, PoolBusyError
from server.maps.persistence import npz_bytes

if TYPE_CHECKING:
    from server.maps.revisions import RevisionStore

#: Largest accepted upload (bytes).
MAX_UPLOAD_BYTES = 32 * 1024 * 1024
#: Largest map accepted by an upload (cells, e.g. 2048 x 2048: 102 m square at 5 cm).
MAX_MAP_CELLS = 2048 * 2048

#: The keep-out mask's image name (in the zip and as a download).
KEEPOUT_PGM = "keepout.pgm"

_T = TypeVar("_T")
router = APIRouter(prefix="/api", tags=["map"])
UserDep = Annotated[Principal, Depends(require_user)]
OperatorDep = Annotated[Principal, Depends(require_operator)]
_changing = [Depends(check_origin)]


class MapOut(BaseModel):
    map_version: int
    width: int
    height: int
    resolution_m: float
    origin_x_m: float
    origin_y_m: float


class SavedOut(BaseModel):
    saved: bool
    path: str


def _runtime(request: Request) -> RobotRuntime:
    return get_state(request).need_runtime()


def _exports(request: Request) -> BoundedPool:
    return get_state(request).need_exports()


async def _off_loop(request: Request, fn: Callable[..., _T], *args: Any) -> _T:
    try:
        return await _exports(request).run(fn, *args)
    except PoolBusyError as exc:
        raise HTTPException(
            status.HTTP_503_SERVICE_UNAVAILABLE, "map exports are busy; retry", headers={"Retry-After": "2"}
        ) from exc


def _view(rt: RobotRuntime) -> OccupancyGrid:
    """The map as the console shows it: the live grid with the revisions applied (runs on
    the export pool; reads the live grid while the loop maps on, as a snapshot does).

    A new grid (raw log-odds kept where nothing was edited; edited cells as certain as the
    grid allows, or unknown), so every file format written from it carries the edits.
    """
    live = rt.mapper.grid
    shown = rt.hub.stream.occupancy(wait=True)
    logodds = np.array(live.logodds, dtype=np.float32, copy=True)
    known = np.array(live.known_mask(), dtype=np.bool_, copy=True)
    edited = shown != live.occupancy()
    if edited.any():
        cfg = live.config
        p = np.clip(shown[edited].astype(np.float64) / 100.0, cfg.p_clamp_min, cfg.p_clamp_max)
        logodds[edited] = np.log(p / (1.0 - p)).astype(np.float32)
        known[edited] = shown[edited] >= 0
    return OccupancyGrid.from_logodds(
        logodds, known, live.resolution_m, live.origin_x_m, live.origin_y_m, live.config
    )


def _keepout(rt: RobotRuntime, store: RevisionStore | None) -> KeepoutMask:
    """The active keep-out zones on the live grid's geometry (runs on the export pool: it may
    paint the keep-out layer); an empty mask when there is none."""
    g = rt.mapper.grid
    res, ox, oy, w, h = g.resolution_m, g.origin_x_m, g.origin_y_m, g.width, g.height
    cells = store.keepout_cells((ox, oy, res, w, h)) if store is not None else None
    return KeepoutMask(cells if cells is not None else np.zeros((h, w), dtype=np.bool_), res, ox, oy)


def _download(content: bytes, media: str, name: str) -> Response:
    return Response(
        content,
        media_type=media,
        headers={"Content-Disposition": f'attachment; filename="{name}"', "Cache-Control": "no-store"},
    )


_BINARY: dict[int | str, dict[str, Any]] = {
    200: {"content": {"application/octet-stream": {}}, "description": "the file"}
}


@router.get("/map.pgm", response_class=Response, responses=_BINARY, summary="Map image (PGM P5)")
async def map_pgm(request: Request, user: UserDep) -> Response:
    del user
    rt = _runtime(request)
    pgm, _ = await _off_loop(request, lambda: mapfiles.pgm_yaml_bytes(_view(rt), "map.pgm"))
    return _download(pgm, "image/x-portable-graymap", "map.pgm")


@router.get("/map.yaml", response_class=Response, responses=_BINARY, summary="Map metadata (map_server YAML)")
async def map_yaml(request: Request, user: UserDep) -> Response:
    del user
    g = _runtime(request).mapper.grid
    meta = mapfiles.MapYaml(
        "map.pgm",
        g.resolution_m,
        g.origin_x_m,
        g.origin_y_m,
        0.0,
        False,
        mapfiles.OCCUPIED_THRESH,
        mapfiles.FREE_THRESH,
    )
    return _download(mapfiles.encode_yaml(meta), "application/yaml", "map.yaml")


@router.get("/map.png", response_class=Response, responses=_BINARY, summary="Map image (PNG)")
async def map_png(request: Request, user: UserDep) -> Response:
    del user
    rt = _runtime(request)
    return _download(await _off_loop(request, lambda: mapfiles.png_bytes(_view(rt))), "image/png", "map.png")


@router.get("/map.zip", response_class=Response, responses=_BINARY, summary="PGM + YAML in a zip")
async def map_zip(request: Request, user: UserDep) -> Response:
    del user
    rt = _runtime(request)
    store = get_state(request).revisions

    def build() -> bytes:
        ko_pgm, ko_yaml = _keepout(rt, store).pgm_yaml_bytes(KEEPOUT_PGM)
        extra = {KEEPOUT_PGM: ko_pgm, mapfiles.KEEPOUT_YAML: ko_yaml}
        return mapfiles.map_zip_bytes(_view(rt), extra=extra)

    body = await _off_loop(request, build)
    return _download(body, "application/zip", "map.zip")


@router.get(
    "/map/keepout.pgm", response_class=Response, responses=_BINARY, summary="Keep-out mask image (nav2)"
)
async def keepout_pgm(request: Request, user: UserDep) -> Response:
    del user
    rt, store = _runtime(request), get_state(request).revisions
    pgm, _ = await _off_loop(request, lambda: _keepout(rt, store).pgm_yaml_bytes(KEEPOUT_PGM))
    return _download(pgm, "image/x-portable-graymap", KEEPOUT_PGM)


@router.get(
    "/map/keepout.yaml", response_class=Response, responses=_BINARY, summary="Keep-out mask YAML (nav2)"
)
async def keepout_yaml(request: Request, user: UserDep) -> Response:
    del user
    rt, store = _runtime(request), get_state(request).revisions
    _, yml = await _off_loop(request, lambda: _keepout(rt, store).pgm_yaml_bytes(KEEPOUT_PGM))
    return _download(yml, "application/yaml", mapfiles.KEEPOUT_YAML)


@router.get("/map.npz", response_class=Response, responses=_BINARY, summary="Raw log-odds (numpy npz)")
async def map_npz(request: Request, user: UserDep) -> Response:
    del user
    rt = _runtime(request)
    body = await _off_loop(request, lambda: npz_bytes(_view(rt)))
    return _download(body, "application/octet-stream", "map.npz")


@router.get("/map", response_model=MapOut, summary="Current map geometry and version")
async def map_info(request: Request, user: UserDep) -> MapOut:
    del user
    info = _runtime(request).hub.stream.info()
    return MapOut(
        map_version=info.version,
        width=info.width,
        height=info.height,
        resolution_m=info.resolution_m,
        origin_x_m=info.origin_x_m,
        origin_y_m=info.origin_y_m,
    )


@router.post(
    "/map",
    response_model=MapOut,
    dependencies=_changing,
    summary="Upload a PGM+YAML zip and continue mapping on it (operators)",
    responses={413: {"description": "too large"}, 422: {"description": "not a usable map zip"}},
)
async def upload_map(
    request: Request, user: OperatorDep, file: Annotated[UploadFile, File(description="PGM+YAML zip")]
) -> MapOut:
    del user
    payload = await file.read(MAX_UPLOAD_BYTES + 1)
    if len(payload) > MAX_UPLOAD_BYTES:
        raise HTTPException(status.HTTP_413_CONTENT_TOO_LARGE, f"upload exceeds {MAX_UPLOAD_BYTES} bytes")
    rt = _runtime(request)
    store = get_state(request).revisions

    def load() -> OccupancyGrid:
        grid = mapfiles.load_zip_bytes(payload, rt.mapper.config.grid, MAX_MAP_CELLS)
        if store is not None:  # paint the revisions for the new geometry now, not on the loop
            store.layer_cells((grid.origin_x_m, grid.origin_y_m, grid.resolution_m, grid.width, grid.height))
        return grid

    try:
        grid = await _off_loop(request, load)
    except ValueError as exc:  # MapFileError, and a grid the config refuses
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, str(exc)[:500]) from exc
    rt.replace_grid(grid)
    return await map_info(request, None)  # type: ignore[arg-type]


@router.post(
    "/map/save", response_model=SavedOut, dependencies=_changing, summary="Save the map now (operators)"
)
async def save_map(request: Request, user: OperatorDep) -> SavedOut:
    del user
    saver = get_state(request).need_autosaver()
    saved = await saver.save_now()
    if saver.last_error is not None:
        raise HTTPException(status.HTTP_507_INSUFFICIENT_STORAGE, saver.last_error)
    return SavedOut(saved=saved, path=str(saver.path))
