"""``GET /api/mapping/stats``: the mapper's state sizes, for logged-in users only."""

from __future__ import annotations

from tests.server.harness import VIEWER, Running


async def test_the_stats_show_the_live_graph_without_a_per_scan_trajectory(server: Running) -> None:
    async with server.http() as anon:
        r = await anon.get("/api/mapping/stats")
        assert r.status_code == 401
    cookie = await server.login(VIEWER)
    ws = await server.ws(cookie)
    await ws.wait_for(lambda _: server.runtime.scans_integrated >= 20, 20000, "scans")
    async with server.http(cookies={"amr_session": cookie}) as c:
        r = await c.get("/api/mapping/stats")
    assert r.status_code == 200
    body = r.json()
    assert body["pose_source"] == "scanmatch"
    assert body["scans_integrated"] >= 20
    slam = body["slam"]
    graph = server.runtime.mapper.pose_source.slam.graph  # type: ignore[attr-defined]
    assert 1 <= slam["keyframes"] <= len(graph)
    assert slam["graph_edges"] <= len(graph.edges)
    assert 0 <= slam["loop_edges"] <= slam["graph_edges"]
    # The live server keeps no per-scan trajectory (memory bounded by the keyframes).
    assert slam["trajectory_scans"] == 0
    assert body["submaps"] >= 1
    await ws.close()
