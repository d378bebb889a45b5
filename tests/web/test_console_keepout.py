"""Keep-out zones in the console, end to end: headless Chromium at desktop size against
``amr-console serve --sim``. The operator draws a keep-out rectangle with the revision
tools; it is stored as a ``keep-out`` revision, drawn on the map canvas in its own colour,
and a goal beyond it is planned and driven around it.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import Any

import pytest

from tests.web.test_console_autonomy import CONFIG, client_xy, wait_end, wait_ready, wait_state
from tests.web.test_console_e2e import (
    OPERATOR,
    WAIT_MS,
    Console,
    errors,
    open_console,
    pose,
    release,
    serve_console,
    shot,
    take_lease,
)

pytestmark = pytest.mark.browser
__all__ = ["errors"]

#: The zone, in the start pose's frame (ahead, left), metres: across the lower half of the
#: 2.4 m corridor, so the way past it is above it (the start is the corridor's middle).
AHEAD_M = (0.8, 1.4)
LEFT_M = (-0.6, -0.05)
GOAL_AHEAD_M = 2.8
#: The costmap keeps the robot's centre the lethal radius (0.30 m) away; a cell of slack.
MARGIN_M = 0.25

PIXEL = """([x, y]) => { const v = window.amr.view; v.draw(); const [sx, sy] = v.toScreen(x, y);
  return Array.from(v.ctx.getImageData(Math.round(sx), Math.round(sy), 1, 1).data.slice(0, 3)); }"""
RECORD_POSES = """() => { window.__poses = []; setInterval(() => {
  const p = window.amr.state.pose; if (p) window.__poses.push([p.x_m, p.y_m]); }, 50); }"""


@pytest.fixture(scope="module")
def console(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Console]:
    with serve_console(tmp_path_factory, config=CONFIG) as c:
        yield c


def inside(x: float, y: float, box: tuple[float, float, float, float], grow: float) -> bool:
    return box[0] - grow < x < box[2] + grow and box[1] - grow < y < box[3] + grow


def test_a_drawn_keepout_is_stored_drawn_and_the_path_goes_around_it(
    browser: Any, console: Console, errors: list[str]
) -> None:
    page = open_console(browser, console, OPERATOR, errors)
    try:
        take_lease(page)
        wait_ready(page)
        p = pose(page)
        assert abs(p["theta_rad"]) < 0.1, p  # the sim starts facing along the corridor
        x0, y0 = p["x_m"], p["y_m"]
        box = (x0 + AHEAD_M[0], y0 + LEFT_M[0], x0 + AHEAD_M[1], y0 + LEFT_M[1])
        centre = ((box[0] + box[2]) / 2, (box[1] + box[3]) / 2)
        before = page.evaluate(PIXEL, list(centre))
        # Draw it: the rectangle tool, value keep-out, press at one corner, drag to the other.
        page.select_option("#tool", "rect")
        page.select_option("#cell-value", "keep-out")
        ax, ay = client_xy(page, box[0], box[3])
        bx, by = client_xy(page, box[2], box[1])
        page.mouse.move(ax, ay)
        page.mouse.down()
        page.mouse.move(bx, by, steps=5)
        page.mouse.up()
        page.wait_for_function("window.amr.keepout.shapes.length === 1", timeout=WAIT_MS)
        shape = page.evaluate("window.amr.keepout.shapes[0]")
        assert shape["kind"] == "rect" and shape["value"] == "keep-out"
        xs, ys = sorted((shape["x0_m"], shape["x1_m"])), sorted((shape["y0_m"], shape["y1_m"]))
        drawn = (xs[0], ys[0], xs[1], ys[1])
        assert all(abs(a - b) < 0.1 for a, b in zip(drawn, box, strict=True)), (drawn, box)
        listing = page.evaluate("window.amr.editor.listing")
        assert listing["revisions"][-1]["shapes"][0]["value"] == "keep-out"
        # On the canvas: the zone's colour (magenta) where the map was grey or white.
        after = page.evaluate(PIXEL, list(centre))
        assert max(before) - min(before) < 20, before  # a grey shade before
        r, g, b = after
        assert r > g + 60 and b > g + 60, (before, after)
        page.select_option("#tool", "pan")
        # A goal beyond it, straight ahead: the plan goes round, and so does the robot.
        page.evaluate(RECORD_POSES)
        page.fill("#auto-x", f"{x0 + GOAL_AHEAD_M:.3f}")
        page.fill("#auto-y", f"{y0:.3f}")
        page.click("#auto-form-go")
        st = wait_state(page, ("active", "blocked"))
        page.wait_for_function("window.amr.autonomy.state.path.length >= 2", timeout=WAIT_MS)
        st = page.evaluate("window.amr.autonomy.state")
        path = st["path"]
        beside = [q for q in path if box[0] <= q[0] <= box[2]]
        assert beside, path  # the path passes the zone...
        assert all(q[1] > box[3] + MARGIN_M for q in beside), path  # ...above it, with room
        assert not any(inside(q[0], q[1], box, MARGIN_M) for q in path), path
        shot(page, "keepout-path-desktop")
        end = wait_end(page)
        assert end["state"] == "succeeded", end["reason"]
        driven = page.evaluate("window.__poses")
        assert len(driven) > 10
        assert not any(inside(x, y, box, 0.1) for x, y in driven), [q for q in driven if inside(*q, box, 0.1)]
        assert max(y for x, y in driven if box[0] <= x <= box[2]) > box[3] + 0.15
        shot(page, "keepout-done-desktop")
        assert math.hypot(pose(page)["x_m"] - (x0 + GOAL_AHEAD_M), pose(page)["y_m"] - y0) < 0.3
        # Undo takes the zone back (off the canvas too), redo brings it again.
        page.click("#undo")
        page.wait_for_function("window.amr.keepout.shapes.length === 0", timeout=WAIT_MS)
        r, g, b = page.evaluate(PIXEL, list(centre))
        assert max(r, g, b) - min(r, g, b) < 20, (r, g, b)
        page.click("#redo")
        page.wait_for_function("window.amr.keepout.shapes.length === 1", timeout=WAIT_MS)
        r, g, b = page.evaluate(PIXEL, list(centre))
        assert r > g + 60 and b > g + 60, (r, g, b)
        release(page)
    finally:
        page.context.close()
    assert not errors
