"""Map downloads and upload: ``/api/map.{pgm,yaml,png,zip,npz}``, ``POST /api/map``.

Downloads show the live map with the map revisions applied (what the console shows).
``POST /api/map`` (operators) replaces the live map with an uploaded PGM+YAML zip, so
mapping continues on a known map; anything else gets a 4xx naming the problem.
"""

from __future__ import annotations

import asyncio
from typing import Annotated, Any

import numpy as np
from fastapi import APIRouter, Depends, File, HTTPException, Request, Response, UploadFile, status
from pydantic import BaseModel

from mapping.grid import OccupancyGrid, logit
from server import mapexport
from server.auth import Principal, check_origin, require_operator, require_user
from server.persistence import Autosaver, GridData, encode_npz
from server.runtime import RobotRuntime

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
    rt: RobotRuntime = request.app.state.runtime
    return rt


def _view(request: Request) -> tuple[np.ndarray, OccupancyGrid]:
    rt = _runtime(request)
    return rt.hub.stream.occupancy(), rt.mapper.grid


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
    occ, g = _view(request)
    return _download(mapexport.pgm_bytes(occ, g.resolution_m), "image/x-portable-graymap", "map.pgm")


@router.get("/map.yaml", response_class=Response, responses=_BINARY, summary="Map metadata (map_server YAML)")
async def map_yaml(request: Request, user: UserDep) -> Response:
    del user
    g = _runtime(request).mapper.grid
    body = mapexport.yaml_bytes("map.pgm", g.resolution_m, g.origin_x_m, g.origin_y_m)
    return _download(body, "application/yaml", "map.yaml")


@router.get("/map.png", response_class=Response, responses=_BINARY, summary="Map image (PNG)")
async def map_png(request: Request, user: UserDep) -> Response:
    del user
    occ, _ = _view(request)
    return _download(await asyncio.to_thread(mapexport.png_bytes, occ), "image/png", "map.png")


@router.get("/map.zip", response_class=Response, responses=_BINARY, summary="PGM + YAML in a zip")
async def map_zip(request: Request, user: UserDep) -> Response:
    del user
    occ, g = _view(request)
    body = await asyncio.to_thread(mapexport.zip_bytes, occ, g.resolution_m, g.origin_x_m, g.origin_y_m)
    return _download(body, "application/zip", "map.zip")


@router.get("/map.npz", response_class=Response, responses=_BINARY, summary="Raw log-odds (numpy npz)")
async def map_npz(request: Request, user: UserDep) -> Response:
    del user
    occ_view, g = _view(request)
    data = GridData.of(g)
    # Apply the revisions to the log-odds too: edited cells become certain (or unknown).
    edited = occ_view != g.occupancy()
    if edited.any():
        p = np.clip(occ_view[edited].astype(np.float64) / 100.0, 0.03, 0.97)
        data.logodds[edited] = np.vectorize(logit)(p).astype(np.float32)
        data.known[edited] = occ_view[edited] >= 0
    body = await asyncio.to_thread(encode_npz, data)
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
    payload = await file.read(mapexport.MAX_UPLOAD_BYTES + 1)
    if len(payload) > mapexport.MAX_UPLOAD_BYTES:
        raise HTTPException(
            status.HTTP_413_CONTENT_TOO_LARGE, f"upload exceeds {mapexport.MAX_UPLOAD_BYTES} bytes"
        )
    try:
        loaded = await asyncio.to_thread(mapexport.load_zip, payload)
    except mapexport.MapFileError as exc:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, str(exc)) from exc
    rt = _runtime(request)
    try:
        grid = OccupancyGrid.from_occupancy(
            loaded.occupancy, loaded.resolution_m, loaded.origin_x_m, loaded.origin_y_m, rt.mapper.config.grid
        )
    except ValueError as exc:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, f"map refused: {exc}") from exc
    rt.replace_grid(grid)
    return await map_info(request, None)  # type: ignore[arg-type]


@router.post(
    "/map/save", response_model=SavedOut, dependencies=_changing, summary="Save the map now (operators)"
)
async def save_map(request: Request, user: OperatorDep) -> SavedOut:
    del user
    saver: Autosaver = request.app.state.autosaver
    saved = await saver.save_now()
    if saver.last_error is not None:
        raise HTTPException(status.HTTP_507_INSUFFICIENT_STORAGE, saver.last_error)
    return SavedOut(saved=saved, path=str(saver.path))
