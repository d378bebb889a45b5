"""The 3D view is mounted at /viser/ behind the console's session check and fed by the runtime."""

from __future__ import annotations

from pathlib import Path

import httpx

from server.app_state import get_state
from server.http.auth import COOKIE_NAME
from tests.server.harness import VIEWER, running_server


async def test_viser_behind_the_session(tmp_path: Path) -> None:
    async with running_server(tmp_path / "state", viz3d=True) as server:
        viz = get_state(server.app).viz
        assert viz is not None and viz.port > 0
        async with httpx.AsyncClient(base_url=server.base) as anon:
            assert (await anon.get("/viser/")).status_code == 401
        async with server.http(cookies={COOKIE_NAME: await server.login(VIEWER)}) as c:
            r = await c.get("/viser/")
            assert r.status_code == 200 and "<html" in r.text.lower()
        ws = await server.ws(await server.login(VIEWER))
        await ws.wait_for(lambda c: len(c.of("Scan")) >= 3 and viz.poses_pushed > 0, 5000, "3D fed")
        await ws.close()
