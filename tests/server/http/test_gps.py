"""``GET /api/gps/config``: the configured tile URL, or none (the console's lat/lon grid)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from server.settings import ServerSettings, Settings
from tests.server.harness import VIEWER, running_server


async def test_tile_url_is_served_to_logged_in_users_only(tmp_path: Path) -> None:
    url = "https://tiles.site.example/{z}/{x}/{y}.png"
    settings = Settings(server=replace(ServerSettings(), gps_tile_url=url, gps_tile_attribution="site"))
    async with running_server(tmp_path / "state", settings) as srv:
        async with srv.http() as c:
            assert (await c.get("/api/gps/config")).status_code == 401
        cookie = await srv.login(VIEWER)
        async with srv.http(cookies={"amr_session": cookie}) as c:
            assert (await c.get("/api/gps/config")).json() == {"tile_url": url, "attribution": "site"}


async def test_no_tile_url_by_default(tmp_path: Path) -> None:
    async with running_server(tmp_path / "state") as srv:
        cookie = await srv.login(VIEWER)
        async with srv.http(cookies={"amr_session": cookie}) as c:
            assert (await c.get("/api/gps/config")).json() == {"tile_url": None, "attribution": ""}
