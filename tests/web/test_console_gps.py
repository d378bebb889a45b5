"""The GPS world map (web/js/gpsmap.js) in Chromium against ``serve --sim``: the sim's GPS
feeds the fix, its quality and the track; without a tile URL a lat/lon grid is drawn."""

from __future__ import annotations

from typing import Any

import pytest

from tests.web.test_console_e2e import OPERATOR, WAIT_MS, Console, open_console, shot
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
