"""``GET /api/link-trail``: the operator link's quality along the robot's trail (the
link-quality layer the console draws on the map; ``server.control.link``)."""

from __future__ import annotations

from fastapi import APIRouter, Depends, Request
from pydantic import BaseModel

from server.app_state import get_state
from server.http.auth import require_user

router = APIRouter()


class TrailPointOut(BaseModel):
    stamp_ns: int
    x_m: float
    y_m: float
    good: bool
    rtt_s: float | None
    gap_s: float | None
    wifi_dbm: float | None


class LinkTrailOut(BaseModel):
    #: oldest first, one every ``autonomy.trail_spacing_m`` driven
    points: list[TrailPointOut]


@router.get("/api/link-trail", dependencies=[Depends(require_user)], summary="Link quality along the trail")
async def link_trail(request: Request) -> LinkTrailOut:
    autonomy = get_state(request).need_runtime().autonomy
    trail = list(autonomy.link.trail) if autonomy is not None else []
    return LinkTrailOut(
        points=[
            TrailPointOut(
                stamp_ns=p.stamp_ns,
                x_m=round(p.x_m, 3),
                y_m=round(p.y_m, 3),
                good=p.good,
                rtt_s=p.rtt_s,
                gap_s=p.gap_s,
                wifi_dbm=p.wifi_dbm,
            )
            for p in trail
        ]
    )
