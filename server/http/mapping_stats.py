"""``GET /api/mapping/stats``: how big the mapper's state is (read-only, any logged-in user).

For long-run memory checks (``python -m server.bench.longrun``): scans integrated, submaps,
and, with the ``scanmatch`` pose source, the keyframe store, the pose graph and the
per-scan trajectory (``mapping.scanmatch.graph_slam.SlamStats``). Reading list lengths from
the event loop while the pose worker thread appends is safe (each ``len`` is atomic); the
figures of one answer may be one scan apart.
"""

from __future__ import annotations

import dataclasses

from fastapi import APIRouter, Depends, Request
from pydantic import BaseModel

from server.app_state import get_state
from server.http.auth import require_user

router = APIRouter()


class SlamStatsOut(BaseModel):
    keyframes: int
    graph_edges: int
    loop_edges: int
    trajectory_scans: int
    keyframes_merged: int
    loops_closed: int


class MappingStatsOut(BaseModel):
    scans_integrated: int
    submaps: int
    pose_source: str
    #: null unless the pose source is ``scanmatch``
    slam: SlamStatsOut | None


@router.get("/api/mapping/stats", dependencies=[Depends(require_user)], summary="Sizes of the mapper's state")
async def mapping_stats(request: Request) -> MappingStatsOut:
    rt = get_state(request).need_runtime()
    mapper = rt.mapper
    source = mapper.pose_source
    stats = getattr(source, "stats", None)
    slam = SlamStatsOut(**dataclasses.asdict(stats())) if callable(stats) else None
    return MappingStatsOut(
        scans_integrated=rt.scans_integrated,
        submaps=len(mapper.submaps.submaps),
        pose_source=mapper.config.pose_source,
        slam=slam,
    )
