"""The GPS world map (web/js/gpsmap.js) in Chromium against ``serve --sim``: the sim's GPS
feeds the fix, its quality and the track; without a tile URL a lat/lon grid is drawn; with an
offline MBTiles archive (made in the test) the robot serves the tiles itself."""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import Any

import pytest

from sim.sensors import GpsParams
from tests.server.http.test_tile_sources import make_mbtiles, png
from tests.web.test_console_e2e import OPERATOR, WAIT_MS, Console, open_console, serve_console, shot
from tests.web.test_console_e2e import console as console  # the module's own server (fixture)

pytestmark = pytest.mark.browser


def test_the_sims_gps_draws_fix_quality_track_and_an_offline_grid(browser: Any, console: Console) -> None:
    errors: list[str] = []
    page = open_console(browser, console, OPERATOR, errors)
    try:
        page.click("#gps-panel summary")
        page.wait_for_function("window.amr.gps.map && window.amr.gps.map.track.length >= 3", timeout=WAIT_MS)
        status = page.text_content("#gps-status") or ""
        fix = page.evaluate("window.amr.state.telemetry.gps")
        assert f"{fix['satellites']} sat" in status and (
            "GPS" in status or "DGPS" in status or "RTK" in status
        )
        # no tile URL configured: no tile requests, a labelled grid instead
        assert page.evaluate("document.querySelectorAll('#gps-map .leaflet-tile').length") == 0
        labels = page.evaluate("[...document.querySelectorAll('.gps-grid-label')].map((e) => e.textContent)")
        assert len(labels) >= 4 and all(t.endswith("°") for t in labels)
        # the track polyline and the fix marker are on the map, around the fix
        paths = page.evaluate("document.querySelectorAll('#gps-map path.leaflet-interactive').length")
        assert paths >= 2
        centre = page.evaluate(
            "(() => { const c = window.amr.gps.map.map.getCenter(); return [c.lat, c.lng]; })()"
        )
        assert centre == pytest.approx([fix["latitude_deg"], fix["longitude_deg"]], abs=1e-3)
        shot(page, "gps-map-1440")
    finally:
        page.context.close()
    assert errors == []


def test_grid_step_is_one_two_five(browser: Any, console: Console) -> None:
    errors: list[str] = []
    page = open_console(browser, console, OPERATOR, errors)
    try:
        steps = page.evaluate(
            "(async () => { const { gridStep } = await import('/js/gpsmap.js');"
            " return [gridStep(60), gridStep(0.01), gridStep(0.0007)]; })()"
        )
    finally:
        page.context.close()
    assert steps == pytest.approx([10, 0.002, 0.0002])


def _xyz(lat_deg: float, lon_deg: float, z: int) -> tuple[int, int]:
    """The Web Mercator tile holding a point (XYZ, y down from the north)."""
    n = 1 << z
    lat = math.radians(lat_deg)
    x = int((lon_deg + 180.0) / 360.0 * n)
    y = int((1.0 - math.asinh(math.tan(lat)) / math.pi) / 2.0 * n)
    return x, y


@pytest.fixture(scope="module")
def offline_console(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Console]:
    d = tmp_path_factory.mktemp("tiles")
    # a site survey: zoom 17 only, 9 x 9 tiles around the sim's GPS origin, a checkerboard
    x0, y0 = _xyz(GpsParams().lat0_deg, GpsParams().lon0_deg, 17)
    tiles = {
        (17, x, y): png((90, 150, 90) if (x + y) % 2 else (170, 200, 140), 256)
        for x in range(x0 - 4, x0 + 5)
        for y in range(y0 - 4, y0 + 5)
    }
    meta = {"attribution": "test survey", "minzoom": "17", "maxzoom": "17"}
    archive = make_mbtiles(d / "site.mbtiles", tiles, meta)
    config = d / "robot.toml"
    config.write_text(f"[server]\ngps_tiles_file = {str(archive)!r}\n")
    with serve_console(tmp_path_factory, "--config", str(config)) as c:
        yield c


def test_an_offline_archive_is_served_by_the_robot(browser: Any, offline_console: Console) -> None:
    errors: list[str] = []
    page = open_console(browser, offline_console, OPERATOR, errors)
    answers: list[tuple[str, int]] = []
    page.on("response", lambda r: answers.append((r.url, r.status)) if "/api/gps/tiles/" in r.url else None)
    try:
        page.click("#gps-panel summary")
        page.wait_for_function("window.amr.gps.map && window.amr.gps.map.track.length >= 1", timeout=WAIT_MS)
        page.wait_for_function(
            "document.querySelectorAll('#gps-map img.leaflet-tile-loaded').length >= 1", timeout=WAIT_MS
        )
        assert "offline archive" in (page.text_content("#gps-source") or "")
        assert page.evaluate("document.querySelectorAll('.gps-grid-label').length") == 0  # no grid
        assert answers and all(status == 200 for _, status in answers), answers
        # zoomed in past the archive's deepest level (17): its zoom-17 tiles are scaled up
        assert all("/api/gps/tiles/17/" in url for url, _ in answers), answers
        assert "test survey" in (page.text_content("#gps-map .leaflet-control-attribution") or "")
        page.locator("#gps-map").scroll_into_view_if_needed()
        shot(page, "gps-map-offline-1440")
    finally:
        page.context.close()
    assert errors == []
