"""``GET /api/gps/config`` and ``/api/gps/tiles``: the robot's offline archive first, else the
configured tile URL, else none (the console's lat/lon grid), under a real uvicorn."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from server.settings import ServerSettings, Settings
from tests.server.harness import VIEWER, running_server
from tests.server.http.test_tile_sources import TILES, make_mbtiles, make_pmtiles


async def test_tile_url_is_served_to_logged_in_users_only(tmp_path: Path) -> None:
    url = "https://tiles.site.example/{z}/{x}/{y}.png"
    settings = Settings(server=replace(ServerSettings(), gps_tile_url=url, gps_tile_attribution="site"))
    async with running_server(tmp_path / "state", settings) as srv:
        async with srv.http() as c:
            assert (await c.get("/api/gps/config")).status_code == 401
        cookie = await srv.login(VIEWER)
        async with srv.http(cookies={"amr_session": cookie}) as c:
            assert (await c.get("/api/gps/config")).json() == {
                "source": "url",
                "tile_url": url,
                "attribution": "site",
                "min_zoom": 0,
                "max_zoom": 20,
                "offline_error": None,
            }


async def test_no_tile_url_by_default(tmp_path: Path) -> None:
    async with running_server(tmp_path / "state") as srv:
        cookie = await srv.login(VIEWER)
        async with srv.http(cookies={"amr_session": cookie}) as c:
            config = (await c.get("/api/gps/config")).json()
            assert (config["source"], config["tile_url"], config["offline_error"]) == ("grid", None, None)
            r = await c.get("/api/gps/tiles/0/0/0")
            assert r.status_code == 404 and "no offline GPS tiles" in r.json()["detail"]


async def test_offline_archive_is_served_and_wins_over_the_url(tmp_path: Path) -> None:
    for archive in (
        make_mbtiles(tmp_path / "site.mbtiles", TILES),
        make_pmtiles(tmp_path / "site.pmtiles", TILES),
    ):
        server = replace(
            ServerSettings(), gps_tiles_file=str(archive), gps_tile_url="https://t.example/{z}/{x}/{y}"
        )
        async with running_server(tmp_path / "state", Settings(server=server)) as srv:
            async with srv.http() as c:
                assert (await c.get("/api/gps/tiles/0/0/0")).status_code == 401
            cookie = await srv.login(VIEWER)
            async with srv.http(cookies={"amr_session": cookie}) as c:
                config = (await c.get("/api/gps/config")).json()
                assert config["source"] == "offline" and config["tile_url"] == "/api/gps/tiles/{z}/{x}/{y}"
                assert (config["min_zoom"], config["max_zoom"]) == (0, 3)
                for (z, x, y), data in TILES.items():
                    r = await c.get(f"/api/gps/tiles/{z}/{x}/{y}")
                    assert r.status_code == 200 and r.content == data
                    assert r.headers["content-type"] == "image/png"
                missing = await c.get("/api/gps/tiles/2/1/1")
                assert missing.status_code == 404 and "no tile 2/1/1" in missing.json()["detail"]
                outside = await c.get("/api/gps/tiles/2/4/0")
                assert outside.status_code == 404 and "outside zoom 2" in outside.json()["detail"]
                for bad in ("31/0/0", "1/a/0", "1/0/-1", "1/0/0.5", "-1/0/0"):
                    assert (await c.get(f"/api/gps/tiles/{bad}")).status_code == 422, bad


async def test_a_bad_archive_falls_back_to_the_url_and_says_why(tmp_path: Path) -> None:
    bad = tmp_path / "site.mbtiles"
    bad.write_bytes(b"not sqlite at all")
    url = "https://t.example/{z}/{x}/{y}"
    server = replace(ServerSettings(), gps_tiles_file=str(bad), gps_tile_url=url)
    async with running_server(tmp_path / "state", Settings(server=server)) as srv:
        cookie = await srv.login(VIEWER)
        async with srv.http(cookies={"amr_session": cookie}) as c:
            config = (await c.get("/api/gps/config")).json()
            assert (config["source"], config["tile_url"]) == ("url", url)
            assert "neither an MBTiles" in config["offline_error"]
            assert (await c.get("/api/gps/tiles/0/0/0")).status_code == 404
