"""``GET /api/link-trail``: the link quality along the trail, for logged-in users only."""

from __future__ import annotations

import itertools
import math

from tests.server.control.test_teleop import drive_for, holder
from tests.server.harness import VIEWER, Running


async def test_the_trail_records_the_link_where_the_robot_drove(server: Running) -> None:
    async with server.http() as anon:
        r = await anon.get("/api/link-trail")
        assert r.status_code == 401
    ws = await holder(server)
    start = server.runtime.mapper.pose
    seq = 1
    while (
        math.hypot(server.runtime.mapper.pose.x_m - start.x_m, server.runtime.mapper.pose.y_m - start.y_m)
        < 0.8
    ):
        seq = await drive_for(ws, 0.3, seq)
    cookie = await server.login(VIEWER)
    async with server.http(cookies={"amr_session": cookie}) as c:
        r = await c.get("/api/link-trail")
    assert r.status_code == 200
    points = r.json()["points"]
    assert len(points) >= 3  # one every 0.25 m driven
    assert all(p["good"] for p in points[1:])  # drive commands at 20 Hz: a good link all the way
    gaps = [math.hypot(b["x_m"] - a["x_m"], b["y_m"] - a["y_m"]) for a, b in itertools.pairwise(points)]
    assert min(gaps) >= 0.25 - 1e-6
    assert [p["stamp_ns"] for p in points] == sorted(p["stamp_ns"] for p in points)
    await ws.close()
