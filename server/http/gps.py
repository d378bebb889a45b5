"""``GET /api/gps/config``: where the console's GPS world map gets its tiles.

The robot has no internet. ``server.gps_tile_url`` names a ``{z}/{x}/{y}`` tile URL the
operator's browser can reach (a site tile server, or a public one when the operator's device
is online); without it the console draws a plain latitude/longitude grid under the track.
"""

from __future__ import annotations

from fastapi import APIRouter, Depends, Request
from pydantic import BaseModel

from server.app_state import get_state
from server.http.auth import require_user

router = APIRouter()


class GpsConfig(BaseModel):
    tile_url: str | None
    attribution: str


@router.get("/api/gps/config", dependencies=[Depends(require_user)])
async def gps_config(request: Request) -> GpsConfig:
    server = get_state(request).need_settings().server
    return GpsConfig(tile_url=server.gps_tile_url, attribution=server.gps_tile_attribution)
