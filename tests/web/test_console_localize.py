"""``web/js/localize.js`` in headless Chromium against a real server restarted on a saved map:
the "NOT LOCALIZED" banner with the first guess at desktop, tablet and phone sizes (nothing
spills sideways, controls at least 44 px), then the "Set pose" tool (press, drag, release)
localizes the robot on the server and the banner goes."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mapping.types import Pose2D
from server.app import create_app
from server.app_state import get_state
from server.bench.localize import sim_config, survey_map
from server.settings import ServerSettings, Settings
from sim.world import corridor_office_world
from tests.server.control.test_localization import _saved_state, _with_search
from tests.server.harness import OPERATOR, make_users
from tests.util import MS, free_port
from tests.web.app_thread import serve_in_thread
from tests.web.test_console_e2e import shot
from tests.web.test_console_layout import FRAMES, IN_VIEW, SIZES, SPILLS

pytestmark = pytest.mark.browser

WAIT_MS = 20_000 * MS * 1000  # Playwright takes milliseconds; the machine is shared
GUESS = Pose2D(3.0, 2.0, 0.1)


@dataclasses.dataclass
class Server:
    base: str
    app: Any


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    state: Path = tmp_path_factory.mktemp("localize") / "state"
    grid = survey_map(corridor_office_world(), sim_config(), np.random.default_rng(7))
    _saved_state(state, grid, GUESS)
    make_users(state)
    port = free_port()
    settings = Settings(
        server=dataclasses.replace(ServerSettings(), port=port, state_dir=str(state), sim=True, viz3d=False)
    )
    app = create_app(settings, start_devices=_with_search(False))
    with serve_in_thread(app, port, "localize-server"):
        yield Server(f"http://127.0.0.1:{port}", app)


def _operator_page(browser: Any, server: Server, size: str) -> Any:
    ctx = browser.new_context(**SIZES[size])
    page = ctx.new_page()
    page.errors = []
    page.on("pageerror", lambda e: page.errors.append(str(e)))
    page.goto(f"{server.base}/")
    page.fill("#username", OPERATOR[0])
    page.fill("#password", OPERATOR[1])
    page.click("#login-button")
    page.wait_for_url(f"{server.base}/", timeout=WAIT_MS)
    online = "window.amr && window.amr.state.connected && window.amr.view.grid"
    page.wait_for_function(online, timeout=WAIT_MS)
    page.click("#take-lease")
    page.wait_for_selector("#set-pose", state="visible", timeout=WAIT_MS)
    return page


@pytest.mark.parametrize("size", ["desktop", "tablet", "phone"])
def test_not_localized_banner_and_first_guess_fit_every_size(browser: Any, server: Server, size: str) -> None:
    page = _operator_page(browser, server, size)
    try:
        page.wait_for_selector("#loc-banner", state="visible", timeout=WAIT_MS)
        text = page.inner_text("#loc-banner")
        assert "NOT LOCALIZED" in text and "scans are not mapped" in text
        assert "x 3.00 m, y 2.00 m" in text  # the first guess, from the autosave's pose file
        assert page.inner_text("#loc-state") == "NOT LOCALIZED"
        page.evaluate(FRAMES, 5)
        spill = page.evaluate(SPILLS)
        assert spill["scrollWidth"] <= spill["W"], spill
        assert spill["out"] == [], spill["out"]
        assert page.evaluate(IN_VIEW, "#loc-banner") and page.evaluate(IN_VIEW, "#estop")
        for sel in ("#set-pose", "#use-guess"):
            box = page.locator(sel).bounding_box()
            assert box is not None and box["width"] >= 44 and box["height"] >= 44, (sel, box)
        shot(page, f"localize-{size}")
        assert page.errors == []
    finally:
        page.click("#release-lease")
        page.context.close()


def test_set_pose_tool_press_drag_release_localizes_the_robot(browser: Any, server: Server) -> None:
    page = _operator_page(browser, server, "desktop")
    try:
        page.wait_for_selector("#loc-banner", state="visible", timeout=WAIT_MS)
        page.click("#set-pose")
        assert page.get_attribute("#set-pose", "aria-pressed") == "true"
        page.evaluate(FRAMES, 3)  # any layout change has been drawn
        box = page.locator("#map").bounding_box()
        assert box is not None
        x0, y0 = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
        # Where the press lands in the world, by the console's own transform.
        world = page.evaluate(
            """([cx, cy]) => {
          const v = window.amr.view, r = v.canvas.getBoundingClientRect();
          const k = v.canvas.width / r.width;
          return v.toWorld((cx - r.left) * k, (cy - r.top) * k);
        }""",
            [x0, y0],
        )
        page.mouse.move(x0, y0)
        page.mouse.down()
        page.mouse.move(x0 + 30, y0 - 30, steps=4)  # up and right on screen: heading +45 deg
        shot(page, "localize-set-pose-drag")
        page.mouse.move(x0 + 60, y0 - 60, steps=4)
        page.mouse.up()
        page.wait_for_selector("#loc-banner", state="hidden", timeout=WAIT_MS)
        assert page.inner_text("#loc-state") == "localized (operator)"
        rt = get_state(server.app).need_runtime()
        assert rt.localization.localized and rt.localization.source == "operator"
        pose = rt.pose
        assert math.hypot(pose.x_m - world[0], pose.y_m - world[1]) < 0.3, (pose, world)
        assert abs(pose.theta_rad - math.pi / 4) < math.radians(10), pose
        shot(page, "localize-set-pose-done")
        assert page.errors == []
    finally:
        page.click("#release-lease")
        page.context.close()
