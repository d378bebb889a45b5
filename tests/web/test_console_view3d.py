"""The 3D view's layouts and the edit marks, in headless Chromium against ``serve --sim``
at desktop (1440x900), tablet (820x1180) and phone (390x844): the split and large layouts
put the proxied viser view beside the 2D map without spilling past the viewport, the choice
survives a reload, and "mark edits" tints hand-edited cells in the 2D map and switches the
shared 3D scene."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest

from tests.web.test_console_e2e import WAIT_MS, Console, shot, wait_online
from tests.web.test_console_e2e import console as console  # the module's own server (fixture)
from tests.web.test_console_layout import FRAMES, IN_VIEW, SPILLS, login

pytestmark = pytest.mark.browser

BOXES = """() => Object.fromEntries(['#map-stage', '#map-wrap', '#viser', '#estop'].map((s) => {
  const r = document.querySelector(s).getBoundingClientRect();
  return [s, { x: r.left, y: r.top, w: r.width, h: r.height }];
}))"""


@pytest.fixture
def pages() -> Iterator[list[Any]]:
    opened: list[Any] = []
    yield opened
    for p in opened:
        p.context.close()


def _no_spill(page: Any) -> None:
    page.evaluate(FRAMES, 5)
    spill = page.evaluate(SPILLS)
    assert spill["scrollWidth"] <= spill["W"], spill
    assert spill["out"] == [], spill["out"]
    assert page.evaluate(IN_VIEW, "#estop")


def _inside(inner: dict[str, float], outer: dict[str, float]) -> bool:
    return bool(
        inner["x"] >= outer["x"] - 0.5
        and inner["y"] >= outer["y"] - 0.5
        and inner["x"] + inner["w"] <= outer["x"] + outer["w"] + 0.5
        and inner["y"] + inner["h"] <= outer["y"] + outer["h"] + 0.5
    )


@pytest.mark.parametrize("size", ["desktop", "tablet", "phone"])
def test_split_and_large_layouts_show_the_3d_view_beside_the_map(
    browser: Any, console: Console, size: str, pages: list[Any]
) -> None:
    page = login(browser, console, size)
    pages.append(page)
    assert page.get_attribute("#viser", "src") is None  # panel layout: not loaded until opened
    with page.expect_websocket(lambda ws: "/viser" in ws.url, timeout=WAIT_MS) as sock:
        page.select_option("#view3d-layout", "split")
    sock.value.wait_for_event("framereceived", timeout=WAIT_MS)  # viser's client is live
    assert page.evaluate("document.getElementById('viser').parentElement.id") == "view3d-slot"
    page.evaluate(FRAMES, 10)
    b = page.evaluate(BOXES)
    _no_spill(page)
    assert b["#map-wrap"]["w"] > 100 and b["#map-wrap"]["h"] > 150
    assert b["#viser"]["w"] > 100 and b["#viser"]["h"] > 150
    if size in ("phone", "tablet"):  # 900 CSS px or narrower: stacked, the 3D view under the map
        assert b["#viser"]["y"] >= b["#map-wrap"]["y"] + b["#map-wrap"]["h"] - 0.5
    else:  # side by side, neither covering the other
        assert b["#viser"]["x"] >= b["#map-wrap"]["x"] + b["#map-wrap"]["w"] - 0.5
        # both start on the first screen and end inside its width (a link banner may push
        # the page down a little: the header wraps it)
        width, height = page.evaluate("[innerWidth, innerHeight]")
        for box in (b["#viser"], b["#map-wrap"]):
            assert 0 <= box["y"] < height / 2 and box["x"] + box["w"] <= width
    shot(page, f"view3d-split-{size}")

    page.select_option("#view3d-layout", "large")
    page.evaluate(FRAMES, 10)
    b = page.evaluate(BOXES)
    _no_spill(page)
    # the 3D view fills the map area; the 2D map is an inset inside it
    assert b["#viser"]["w"] >= 0.95 * b["#map-stage"]["w"]
    assert _inside(b["#map-wrap"], b["#viser"])
    assert b["#map-wrap"]["w"] * b["#map-wrap"]["h"] < 0.3 * b["#viser"]["w"] * b["#viser"]["h"]
    assert page.evaluate("window.amr.view.canvas.width") > 0  # the inset map is drawn at its size
    shot(page, f"view3d-large-{size}")

    page.reload()
    wait_online(page)
    assert page.input_value("#view3d-layout") == "large"  # kept across a reload
    assert page.evaluate("document.getElementById('viser').parentElement.id") == "view3d-slot"

    page.select_option("#view3d-layout", "panel")
    assert page.evaluate("document.getElementById('viser').parentElement.id") != "view3d-slot"
    assert page.locator("#view3d-slot").is_hidden()
    _no_spill(page)
    assert page.errors == []


def test_mark_edits_tints_hand_edits_in_2d_and_switches_the_3d_view(
    browser: Any, console: Console, pages: list[Any]
) -> None:
    page = login(browser, console, "desktop")
    pages.append(page)
    rect = {"kind": "rect", "x0_m": 0.0, "y0_m": 0.0, "x1_m": 1.0, "y1_m": 1.0, "value": "occupied"}
    origin = {"Origin": console.base}
    assert page.request.post(f"{console.base}/api/revisions", data={"shapes": [rect]}, headers=origin).ok
    page.evaluate("window.amr.editor.refresh()")
    assert page.is_checked("#mark-edits")  # on by default
    page.wait_for_function("window.amr.view.editedCellsShown() > 0", timeout=WAIT_MS)
    marked = page.evaluate("window.amr.view.editedCellsShown()")
    edits = page.request.get(f"{console.base}/api/map/edits").json()
    assert marked == edits["cells"] > 0
    with page.expect_response(lambda r: r.url.endswith("/api/view3d") and r.request.method == "PUT") as put:
        page.uncheck("#mark-edits")
    assert put.value.json() == {"available": True, "mark_edits": False}
    assert page.evaluate("window.amr.view.editedCellsShown()") == 0
    assert page.request.get(f"{console.base}/api/view3d").json()["mark_edits"] is False
    with page.expect_response(lambda r: r.url.endswith("/api/view3d") and r.request.method == "PUT") as put:
        page.check("#mark-edits")
    assert put.value.json()["mark_edits"] is True
    page.wait_for_function("window.amr.view.editedCellsShown() > 0", timeout=WAIT_MS)
    shot(page, "view3d-marked-edits")
    revs = page.request.get(f"{console.base}/api/revisions").json()["revisions"]
    last = revs[-1]["id"]
    assert page.request.post(f"{console.base}/api/revisions/{last}/revert", headers=origin).ok
    assert page.errors == []
