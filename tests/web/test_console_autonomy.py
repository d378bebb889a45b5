"""Supervised autonomy in the console, end to end: headless Chromium against
``amr-console serve --sim`` (the real drivers over ptys, the safety supervisor, the
navigator thread). Click-to-go reaches the goal; a key press pre-empts a mission; Esc
latches the e-stop during one; a viewer sees the path and the status, not the controls.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import Any

import pytest

from tests.web.test_console_e2e import (
    OPERATOR,
    VIEWER,
    WAIT_MS,
    Console,
    errors,
    open_console,
    pose,
    release,
    serve_console,
    shot,
    take_lease,
    tracks_stopped,
)

pytestmark = pytest.mark.browser
__all__ = ["errors"]  # the module's fixture (with the console below)

#: The browser shares 2 loaded cores with the server and other helpers' work: its 15 Hz
#: heartbeat can pause longer than the default 0.25 s link timeout there, which would
#: (rightly) stop the robot. The link-loss behaviour is tested in tests/server/control.
CONFIG = "[autonomy]\nlink_timeout_s = 1.5\n"


@pytest.fixture(scope="module")
def console(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Console]:
    with serve_console(tmp_path_factory, config=CONFIG) as c:
        yield c


GOAL_WAIT_MS = 6 * WAIT_MS


def wait_ready(page: Any) -> None:
    page.wait_for_function(
        "(() => { const s = window.amr.autonomy.state; return s && s.ready; })()", timeout=4 * WAIT_MS
    )


def ahead(page: Any, distance_m: float) -> tuple[float, float, float]:
    p = pose(page)
    th = p["theta_rad"]
    return p["x_m"] + distance_m * math.cos(th), p["y_m"] + distance_m * math.sin(th), th


def client_xy(page: Any, x_m: float, y_m: float) -> tuple[float, float]:
    """Where the world point is on the screen now (viewport CSS px), map scrolled into view."""
    xy: list[float] = page.evaluate(
        "([x, y]) => { const v = window.amr.view; v.canvas.scrollIntoView({block: 'center'});"
        " const [sx, sy] = v.toScreen(x, y); const r = v.canvas.getBoundingClientRect();"
        " const k = v.canvas.width / r.width; return [r.left + sx / k, r.top + sy / k]; }",
        [x_m, y_m],
    )
    return xy[0], xy[1]


def place_goal(page: Any, x_m: float, y_m: float, heading_rad: float | None) -> None:
    """The goal tool: press on the map at the goal, drag toward the heading, let go."""
    page.click("#auto-goal")
    assert page.get_attribute("#auto-goal", "aria-pressed") == "true"
    cx, cy = client_xy(page, x_m, y_m)
    page.mouse.move(cx, cy)
    page.mouse.down()
    if heading_rad is not None:
        page.mouse.move(cx + 40 * math.cos(heading_rad), cy - 40 * math.sin(heading_rad), steps=4)
    page.mouse.up()


def wait_state(page: Any, states: tuple[str, ...], timeout: float = WAIT_MS) -> dict[str, Any]:
    try:
        page.wait_for_function(
            "(states) => { const s = window.amr.autonomy.state; return s && states.includes(s.state); }",
            arg=list(states),
            timeout=timeout,
        )
    except Exception as exc:  # say where it stood
        shot(page, "autonomy-timeout")
        seen = page.evaluate("[window.amr.autonomy.state, window.amr.state.safety, window.amr.state.pose]")
        raise AssertionError(f"autonomy never reached {states}: {seen}") from exc
    st: dict[str, Any] = page.evaluate("window.amr.autonomy.state")
    return st


PAUSED_BY_FAULT = (
    "(() => { const s = window.amr.autonomy.state;"
    " return s.state === 'paused' && (s.reason || '').includes('fault'); })()"
)
NO_FAULT = "(() => !window.amr.state.safety.reasons.some((r) => r.includes('fault')))()"


def resume_after_fault(page: Any) -> None:
    """On this loaded machine the sim's PLC link may fault for a moment (a corrupt reply),
    which pauses the mission, as it should; the operator resumes it once it clears."""
    page.wait_for_function(NO_FAULT, timeout=WAIT_MS)
    page.wait_for_selector("#auto-resume:enabled", timeout=WAIT_MS)
    page.click("#auto-resume")
    page.wait_for_function(f"!{PAUSED_BY_FAULT}", timeout=WAIT_MS)


def wait_end(page: Any, timeout: float = GOAL_WAIT_MS, resumes: int = 20) -> dict[str, Any]:
    """The mission's end state, resuming it after transient device faults."""
    ends = "['succeeded', 'failed', 'cancelled'].includes(window.amr.autonomy.state.state)"
    for _ in range(resumes):
        page.wait_for_function(f"{ends} || {PAUSED_BY_FAULT}", timeout=timeout)
        if not page.evaluate(PAUSED_BY_FAULT):
            break
        resume_after_fault(page)
    return wait_state(page, ("succeeded", "failed", "cancelled"), timeout)


def wait_moving(page: Any) -> None:
    page.wait_for_function(
        "(() => { const t = window.amr.state.telemetry;"
        " return t && (t.left_cmd_mps !== 0 || t.right_cmd_mps !== 0); })()",
        timeout=2 * WAIT_MS,
    )


def test_click_to_go_reaches_the_goal(browser: Any, console: Console, errors: list[str]) -> None:
    page = open_console(browser, console, OPERATOR, errors)
    try:
        take_lease(page)
        wait_ready(page)
        x, y, th = ahead(page, 1.5)
        place_goal(page, x, y, th)
        st = wait_state(page, ("active", "blocked"))
        assert st["mode"] == "goal" and st["owner"] == OPERATOR[0]
        assert abs(st["goal"]["x_m"] - x) < 0.1 and abs(st["goal"]["y_m"] - y) < 0.1
        assert st["goal"]["theta_rad"] is not None  # the drag gave it a heading
        wait_moving(page)
        page.wait_for_function("window.amr.autonomy.state.path.length >= 2", timeout=WAIT_MS)
        assert "autonomy: active" in page.text_content("#auto-state") or "blocked" in page.text_content(
            "#auto-state"
        )
        shot(page, "autonomy-goal-desktop")
        end = wait_state(page, ("succeeded", "failed", "cancelled"), GOAL_WAIT_MS)
        assert end["state"] == "succeeded", end["reason"]
        p = pose(page)
        assert math.hypot(p["x_m"] - x, p["y_m"] - y) <= 0.25
        tracks_stopped(page)
        assert "succeeded" in page.text_content("#auto-state")
        release(page)
    finally:
        page.context.close()
    assert not errors


def test_a_key_press_preempts_autonomy(browser: Any, console: Console, errors: list[str]) -> None:
    page = open_console(browser, console, OPERATOR, errors)
    try:
        take_lease(page)
        wait_ready(page)
        x, y, _ = ahead(page, 3.0)
        # the keyboard way to a goal: the coordinate form
        page.fill("#auto-x", f"{x:.2f}")
        page.fill("#auto-y", f"{y:.2f}")
        page.click("#auto-form-go")
        wait_state(page, ("active", "blocked"))
        wait_moving(page)
        page.locator("#map").focus()
        page.keyboard.down("Space")  # the deadman: teleop input
        st = wait_state(page, ("cancelled",))
        assert "pre-empted: teleop input" in st["reason"]
        assert "teleop input" in page.text_content("#auto-reason")
        page.keyboard.up("Space")
        tracks_stopped(page)
        release(page)
    finally:
        page.context.close()
    assert not errors


def test_esc_latches_the_estop_during_autonomy(browser: Any, console: Console, errors: list[str]) -> None:
    page = open_console(browser, console, OPERATOR, errors)
    viewer = open_console(browser, console, VIEWER, errors)
    try:
        take_lease(page)
        wait_ready(page)
        x, y, _ = ahead(page, 3.0)
        place_goal(page, x, y, None)
        wait_state(page, ("active", "blocked"))
        wait_moving(page)
        # the viewer sees the mission and its path, and no controls
        viewer.wait_for_function(
            "(() => { const s = window.amr.autonomy.state;"
            " return s && s.state === 'active' && s.path.length >= 2; })()",
            timeout=WAIT_MS,
        )
        assert viewer.is_visible("#auto-state") and not viewer.is_visible("#auto-goal")
        assert "by olga" in viewer.text_content("#auto-state")
        shot(viewer, "autonomy-viewer")
        page.keyboard.press("Escape")
        page.wait_for_function("window.amr.state.safety && window.amr.state.safety.estop", timeout=WAIT_MS)
        st = wait_state(page, ("cancelled",))
        assert "e-stop" in st["reason"]
        tracks_stopped(page)
        page.click("#estop-reset")
        page.wait_for_function("!window.amr.state.safety.estop", timeout=WAIT_MS)
        release(page)
    finally:
        viewer.context.close()
        page.context.close()
    assert not errors


EXPLORED = "window.amr.explored.msg"


def test_explore_shows_the_explored_area_rising_at_every_size(
    browser: Any, console: Console, errors: list[str]
) -> None:
    from tests.web.test_console_layout import FRAMES, SPILLS, login

    page = open_console(browser, console, OPERATOR, errors)
    others: list[Any] = []
    try:
        take_lease(page)
        wait_ready(page)
        page.click("#auto-explore")
        st = wait_state(page, ("active", "blocked"))
        assert st["mode"] == "explore"
        started = f"{EXPLORED} && {EXPLORED}.active && {EXPLORED}.samples.length >= 2"
        page.wait_for_function(started, timeout=WAIT_MS)
        first = page.evaluate(EXPLORED)["samples"][0]
        # The figure rises as the robot maps new ground (2 m² more than at the start).
        rose = f"(a0) => {{ const m = {EXPLORED}; return m.active && m.explored_m2 > a0 + 2; }}"
        try:
            for _ in range(5):
                page.wait_for_function(f"({rose})({first[1]}) || {PAUSED_BY_FAULT}", timeout=GOAL_WAIT_MS)
                if page.evaluate(rose, first[1]):
                    break
                resume_after_fault(page)
            assert page.evaluate(rose, first[1])
        except Exception as exc:
            shot(page, "explore-timeout")
            seen = page.evaluate(f"[{EXPLORED}, window.amr.autonomy.state, window.amr.state.pose]")
            raise AssertionError(f"the explored area did not rise: {seen}") from exc
        msg = page.evaluate(EXPLORED)
        times = [t for t, _ in msg["samples"]]
        assert times == sorted(times) and times[0] == 0.0 and msg["mission_s"] >= times[-1]
        assert msg["samples"][-1][1] > first[1]
        text = page.text_content("#auto-area") or ""
        assert text.startswith("explored ") and "m²" in text, text
        assert page.is_visible("#auto-spark")
        ink = page.evaluate(
            "(() => { const c = document.getElementById('auto-spark');"
            " const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;"
            " let n = 0; for (let i = 3; i < d.length; i += 4) if (d[i] > 0) n++; return n; })()"
        )
        assert ink > 20  # the curve is drawn
        page.locator("#auto-explored").scroll_into_view_if_needed()
        shot(page, "explore-progress-desktop")
        # Everyone sees it (the server keeps the curve): tablet and phone, nothing spills.
        for size in ("tablet", "phone"):
            other = login(browser, console, size)
            others.append(other)
            other.wait_for_selector("#auto-explored", state="visible", timeout=WAIT_MS)
            other.evaluate(FRAMES, 5)
            spill = other.evaluate(SPILLS)
            assert spill["scrollWidth"] <= spill["W"], (size, spill)
            assert spill["out"] == [], (size, spill["out"])
            box = other.locator("#auto-explored").bounding_box()
            panel = other.locator("#autonomy-panel").bounding_box()
            assert box is not None and panel is not None and box["width"] > 100
            assert box["x"] + box["width"] <= panel["x"] + panel["width"] + 0.5, (size, box, panel)
            assert "m²" in (other.text_content("#auto-area") or "")
            other.locator("#auto-explored").scroll_into_view_if_needed()
            shot(other, f"explore-progress-{size}")
            assert other.errors == []
        page.click("#auto-cancel")
        wait_state(page, ("cancelled",))
        page.wait_for_function(f"!{EXPLORED}.active", timeout=WAIT_MS)
        assert "(done)" in (page.text_content("#auto-area") or "")
        tracks_stopped(page)
        release(page)
    finally:
        for other in others:
            other.context.close()
        page.context.close()
    assert not errors
