"""The GPS world map's tiles: ``GET /api/gps/config`` and ``GET /api/gps/tiles/{z}/{x}/{y}``.

The robot has no internet. In the order the console uses them:

1. ``server.gps_tiles_file``: an offline MBTiles/PMTiles raster archive on the robot
   (``server.http.tile_sources``), served here; a tile the archive lacks answers 404 (Leaflet
   then leaves that square empty), coordinates outside the zoom's world 404 too, and a
   non-integer or a zoom beyond 30 answers 422.
2. ``server.gps_tile_url``: a ``{z}/{x}/{y}`` tile URL the operator's browser can reach (a
   site tile server, or a public one when the operator's device is online).
3. Neither: the console draws a plain latitude/longitude grid under the track.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, HTTPException, Path, Request, Response, status
from pydantic import BaseModel
from starlette.concurrency import run_in_threadpool

from server.app_state import get_state
from server.http.auth import require_user
from server.http.tile_sources import MAX_ZOOM, in_world

router = APIRouter()

OFFLINE_TILE_URL = "/api/gps/tiles/{z}/{x}/{y}"


class GpsConfig(BaseModel):
    #: "offline" (the robot's archive), "url" (gps_tile_url) or "grid" (no tiles)
    source: str
    tile_url: str | None
    attribution: str
    #: the archive's zoom range (Leaflet scales its deepest tiles up beyond max_zoom)
    min_zoom: int = 0
    max_zoom: int = 20
    #: why the configured archive is not served (then the URL or the grid is used)
    offline_error: str | None = None


@router.get("/api/gps/config", dependencies=[Depends(require_user)])
async def gps_config(request: Request) -> GpsConfig:
    state = get_state(request)
    server = state.need_settings().server
    if state.tiles is not None:
        info = state.tiles.info
        return GpsConfig(
            source="offline",
            tile_url=OFFLINE_TILE_URL,
            attribution=info.attribution,
            min_zoom=info.min_zoom,
            max_zoom=info.max_zoom,
        )
    return GpsConfig(
        source="url" if server.gps_tile_url else "grid",
        tile_url=server.gps_tile_url,
        attribution=server.gps_tile_attribution,
        offline_error=state.tiles_error,
    )


Zoom = Annotated[int, Path(ge=0, le=MAX_ZOOM)]
Coord = Annotated[int, Path(ge=0, le=2**MAX_ZOOM - 1)]
_NOT_FOUND = status.HTTP_404_NOT_FOUND


@router.get(
    "/api/gps/tiles/{z}/{x}/{y}",
    dependencies=[Depends(require_user)],
    response_class=Response,
    responses={200: {"content": {"image/png": {}, "image/jpeg": {}, "image/webp": {}}}},
    summary="One tile of the offline GPS map archive (XYZ numbering)",
)
async def gps_tile(request: Request, z: Zoom, x: Coord, y: Coord) -> Response:
    tiles = get_state(request).tiles
    if tiles is None:
        raise HTTPException(_NOT_FOUND, "no offline GPS tiles are configured")
    if not in_world(z, x, y):
        raise HTTPException(_NOT_FOUND, f"tile {x}/{y} is outside zoom {z}'s 2^{z} x 2^{z} tiles")
    data = await run_in_threadpool(tiles.tile, z, x, y)
    if data is None:
        raise HTTPException(_NOT_FOUND, f"no tile {z}/{x}/{y} in the archive (or over the size limit)")
    cache = {"Cache-Control": "private, max-age=3600"}
    return Response(data, media_type=tiles.info.media_type, headers=cache)
