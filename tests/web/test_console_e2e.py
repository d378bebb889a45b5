"""The console end to end: headless Chromium against ``amr-console serve --sim``.

One server (a subprocess on a free port, temporary state dir, users made with
``amr-console passwd`` reading the password from stdin) is shared by the whole module; the
tests run in file order and each leaves the robot stopped, e-stop clear and the lease free.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import re
import subprocess
import sys
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import pytest
from websockets.sync.client import connect
from websockets.typing import Origin

from server.http.auth import COOKIE_NAME
from tests.util import MS, REPO_ROOT, free_port
from tests.web.app_thread import ThreadServer

pytestmark = pytest.mark.browser

WAIT_MS = 15_000 * MS * 1000  # Playwright takes milliseconds; the sim shares 2 cores
OPERATOR = ("olga", "operator-password")
VIEWER = ("vic", "viewer-password")
SERVE = [sys.executable, "-m", "server", "serve", "--sim", "--host", "127.0.0.1"]
EVENTS_MENTION_DRIVE = "document.getElementById('events').textContent.includes('Drive')"
SHOTS = Path(os.environ.get("AMR_SCREENSHOTS", "/tmp/amr-console-shots"))


@dataclass
class Console:
    base: str
    proc: subprocess.Popen[str]
    state_dir: Path
    log: io.StringIO


def _cli(*args: str, stdin: str | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "server", *args],
        input=stdin,
        capture_output=True,
        text=True,
        cwd=REPO_ROOT,
        timeout=60,
        check=False,
    )


@pytest.fixture(scope="module")
def console(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Console]:
    with serve_console(tmp_path_factory) as c:
        yield c


@contextlib.contextmanager
def serve_console(
    tmp_path_factory: pytest.TempPathFactory, *extra: str, config: str | None = None
) -> Iterator[Console]:
    """``serve --sim`` on a free port with the test users, plus ``extra`` arguments (and
    ``config`` written as its settings file)."""
    state = tmp_path_factory.mktemp("state")
    for (user, pw), role in ((OPERATOR, "operator"), (VIEWER, "viewer")):
        done = _cli("passwd", user, "--role", role, "--state-dir", str(state), stdin=pw + "\n")
        if done.returncode != 0:
            pytest.fail(f"passwd failed: {done.stderr}")
    port = free_port()
    args = list(extra)
    if config is not None:
        path = state / "settings.toml"
        path.write_text(config, encoding="utf-8")
        args += ["--config", str(path)]
    proc = subprocess.Popen(
        [*SERVE, "--port", str(port), "--state-dir", str(state), *args],
        cwd=REPO_ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    log = io.StringIO()
    ready = threading.Event()
    base = f"http://127.0.0.1:{port}"

    def pump() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            log.write(line)
            if "Uvicorn running on" in line:  # logged after the bind ("startup complete" is before)
                ready.set()
        ready.set()

    threading.Thread(target=pump, daemon=True).start()
    ready.wait(60_000 * MS)
    try:
        if proc.poll() is not None or httpx.get(f"{base}/api/health", timeout=5).status_code != 200:
            pytest.fail(f"serve --sim did not start:\n{log.getvalue()[-3000:]}")
        yield Console(base, proc, state, log)
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@pytest.fixture
def errors(console: Console) -> Iterator[list[str]]:
    """Page errors of the test; afterwards, a latched e-stop left by a failed test is reset
    so the next test starts from a clear robot."""
    found: list[str] = []
    yield found
    reset_estop(console)


def reset_estop(console: Console) -> None:
    """Reset a latched e-stop over the websocket, as an operator (no-op when clear)."""
    with httpx.Client(base_url=console.base, headers={"Origin": console.base}, timeout=5) as c:
        c.post("/api/login", json={"username": OPERATOR[0], "password": OPERATOR[1]})
        if not c.get("/api/status").json().get("estop"):
            return
        cookie = c.cookies.get(COOKIE_NAME)
    headers = {"Cookie": f"{COOKIE_NAME}={cookie}"}
    with connect(f"ws{console.base[4:]}/ws", origin=Origin(console.base), additional_headers=headers) as ws:
        ws.send(json.dumps({"type": "EStopReset"}))


def open_console(
    browser: Any, console: Console | ThreadServer, who: tuple[str, str], errors: list[str], init: str = ""
) -> Any:
    """A desktop-sized page of ``console`` logged in as ``who``, once it is online; page errors
    go to ``errors``. Close it with ``page.context.close()``."""
    ctx = browser.new_context(viewport={"width": 1400, "height": 900})
    if init:
        ctx.add_init_script(init)
    page = ctx.new_page()
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(f"{console.base}/")
    assert page.url.endswith("/login")  # no session: nothing but the login page
    page.fill("#username", who[0])
    page.fill("#password", who[1])
    page.click("#login-button")
    page.wait_for_url(f"{console.base}/", timeout=WAIT_MS)
    wait_online(page)
    return page


def wait_online(page: Any) -> None:
    page.wait_for_function(
        "window.amr && window.amr.state.connected && window.amr.view.grid && window.amr.state.pose",
        timeout=WAIT_MS,
    )


def pose(page: Any) -> dict[str, float]:
    p: dict[str, float] = page.evaluate("window.amr.state.pose")
    return p


def take_lease(page: Any) -> None:
    page.click("#take-lease")
    page.wait_for_selector("#drive-panel", state="visible", timeout=WAIT_MS)
    # A new holder starts disarmed; the console's release stream arms it once no device
    # fault blocks motion (a laser or PLC still connecting counts as faulted).
    page.wait_for_function(
        "(() => { const s = window.amr.state.safety; return s && !s.reasons.some("
        "(r) => r.includes('fault') || r.includes('release the deadman')); })()",
        timeout=5 * WAIT_MS,
    )


def release(page: Any) -> None:
    for k in ("KeyW", "KeyA", "Space"):
        page.keyboard.up(k)
    page.click("#release-lease")


def tracks_stopped(page: Any) -> None:
    page.wait_for_function(
        "(() => { const t = window.amr.state.telemetry;"
        " return t && t.left_cmd_mps === 0 && t.right_cmd_mps === 0; })()",
        timeout=WAIT_MS,
    )


def drive_until(page: Any, condition: str, arg: Any = None, keys: tuple[str, ...] = ("KeyW",)) -> None:
    """Hold the deadman and ``keys`` until ``condition`` holds, like an operator would: when the
    server refuses (after a fault it wants the deadman let go once), let go and press again."""
    for k in keys:
        page.keyboard.down(k)
    page.keyboard.down("Space")
    for _ in range(5):
        try:
            page.wait_for_function(condition, arg=arg, timeout=WAIT_MS / 5)
            return
        except Exception:
            if "refused" not in page.text_content("#teleop-state"):
                continue
            page.keyboard.up("Space")
            page.wait_for_function("!window.amr.teleop.last.deadman", timeout=WAIT_MS)
            page.keyboard.down("Space")
    page.wait_for_function(condition, arg=arg, timeout=WAIT_MS / 5)


def shot(page: Any, name: str) -> None:
    SHOTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(SHOTS / f"{name}.png"))


def test_wrong_password_is_explained(browser: Any, console: Console) -> None:
    ctx = browser.new_context()
    page = ctx.new_page()
    try:
        page.goto(f"{console.base}/login")
        page.fill("#username", OPERATOR[0])
        page.fill("#password", "not-the-password")
        page.click("#login-button")
        page.wait_for_function(
            "document.getElementById('login-error').textContent.length > 0", timeout=WAIT_MS
        )
        assert "Wrong user name or password" in page.text_content("#login-error")
        assert page.url.endswith("/login")
    finally:
        ctx.close()


def test_keyboard_drive_maps_and_release_stops(browser: Any, console: Console, errors: list[str]) -> None:
    page = open_console(browser, console, OPERATOR, errors)
    try:
        assert page.is_visible("#estop") and not page.is_visible("#drive-panel")
        page.keyboard.press("Space")  # without the lease: a hint, no motion
        page.wait_for_selector("#toast", state="visible", timeout=WAIT_MS)
        assert "Take control" in page.text_content("#toast")
        take_lease(page)
        assert "this tab" in page.text_content("#lease")
        start = pose(page)
        meta0 = page.text_content("#map-meta") or ""
        page.evaluate("window.__cells0 = Int8Array.from(window.amr.view.grid.cells)")
        # Drive until the pose has moved and the map pixels changed as the simulated robot maps.
        drive_until(
            page,
            "([x, y]) => { const a = window.amr.view.grid.cells, b = window.__cells0;"
            " const moved = Math.hypot(window.amr.state.pose.x_m - x, window.amr.state.pose.y_m - y) > 0.15;"
            " return moved && (a.length !== b.length || a.some((v, i) => v !== b[i])); }",
            [start["x_m"], start["y_m"]],
        )
        shot(page, "driving")
        # The toolbar's map version follows the deltas (read both in one JS task: no race).
        meta, version = page.evaluate(
            "[document.getElementById('map-meta').textContent, window.amr.view.grid.version]"
        )
        assert meta.endswith(f"v{version}") and meta != meta0
        page.keyboard.up("Space")
        tracks_stopped(page)
        assert "stopped" in page.text_content("#teleop-state")
        release(page)
    finally:
        page.context.close()
    assert not errors


def test_hidden_tab_stops_the_tracks(browser: Any, console: Console, errors: list[str]) -> None:
    page = open_console(browser, console, OPERATOR, errors)
    try:
        take_lease(page)
        drive_until(page, "window.amr.state.telemetry && window.amr.state.telemetry.left_cmd_mps > 0")
        page.evaluate(
            "Object.defineProperty(document, 'hidden', {value: true, configurable: true});"
            "document.dispatchEvent(new Event('visibilitychange'))"
        )
        tracks_stopped(page)  # while W and Space are still held down
        page.evaluate(
            "Object.defineProperty(document, 'hidden', {value: false, configurable: true});"
            "document.dispatchEvent(new Event('visibilitychange'))"
        )
        release(page)
    finally:
        page.context.close()
    assert not errors


def test_estop_latches_until_an_operator_resets_it(browser: Any, console: Console, errors: list[str]) -> None:
    page = open_console(browser, console, OPERATOR, errors)
    try:
        take_lease(page)
        page.click("#estop")
        page.wait_for_function("document.getElementById('estop-state').textContent.includes('LATCHED')")
        shot(page, "estop")
        page.keyboard.down("Space")
        page.keyboard.down("KeyW")
        # Driving is refused while latched: the tracks stay at zero and the refusals show.
        page.wait_for_function(EVENTS_MENTION_DRIVE, timeout=WAIT_MS)
        page.wait_for_function(
            "document.getElementById('teleop-state').textContent.startsWith('held, but refused')",
            timeout=WAIT_MS,
        )
        tracks_stopped(page)
        page.keyboard.up("KeyW")
        page.keyboard.up("Space")
        page.wait_for_function("window.amr.state.safety.estop === true")
        page.click("#estop-reset")
        page.wait_for_function("window.amr.state.safety.estop === false", timeout=WAIT_MS)
        tracks_stopped(page)  # a reset never restarts motion
        page.keyboard.press("Escape")  # the keyboard e-stop latches too
        page.wait_for_function("window.amr.state.safety.estop === true", timeout=WAIT_MS)
        page.click("#estop-reset")
        page.wait_for_function("window.amr.state.safety.estop === false", timeout=WAIT_MS)
        release(page)
    finally:
        page.context.close()
    assert not errors


GAMEPAD_STUB = """
window.__pad = { axes: [0, 0, 0, 0], pressed: new Set() };
navigator.getGamepads = () => [{
  id: 'stub pad', index: 0, connected: true, mapping: 'standard', timestamp: performance.now(),
  axes: window.__pad.axes,
  buttons: Array.from({ length: 17 }, (_, i) => {
    const on = window.__pad.pressed.has(i);
    return { pressed: on, value: on ? 1 : 0 };
  }),
}];
"""


def test_a_stubbed_gamepad_drives(browser: Any, console: Console, errors: list[str]) -> None:
    page = open_console(browser, console, OPERATOR, errors, init=GAMEPAD_STUB)
    try:
        take_lease(page)
        start = pose(page)
        page.evaluate("window.__pad.axes[0] = -0.8")  # stick right: turn clockwise
        d = f"window.amr.state.pose.theta_rad - {start['theta_rad']}"
        turned = f"Math.abs(Math.atan2(Math.sin({d}), Math.cos({d}))) > 0.1"  # wrap-safe
        for _ in range(8):
            page.evaluate("window.__pad.pressed.add(4)")  # deadman
            try:
                page.wait_for_function(turned, timeout=WAIT_MS / 5)
                break
            except Exception:  # refused after a fault: let go once, like an operator would
                page.evaluate("window.__pad.pressed.delete(4)")
                page.wait_for_function("!window.amr.teleop.last.deadman", timeout=WAIT_MS)
        assert page.evaluate(turned), "the gamepad never turned the robot"
        assert page.evaluate("window.amr.teleop.last.source") == "gamepad"
        page.evaluate("window.__pad.pressed.delete(4)")
        tracks_stopped(page)
        release(page)
    finally:
        page.context.close()
    assert not errors


def _free_block(page: Any) -> dict[str, float]:
    """World coordinates of a 6x6-cell block of the current map with no occupied cell."""
    found: dict[str, float] | None = page.evaluate(
        """() => {
      const g = window.amr.view.grid;
      for (let r = 10; r + 6 < g.height - 10; r += 3) for (let c = 10; c + 6 < g.width - 10; c += 3) {
        let ok = true;
        for (let i = 0; i < 6 && ok; i++) for (let j = 0; j < 6 && ok; j++) {
          const v = g.cells[(r + i) * g.width + c + j]; ok = v >= 0 && v < 50;
        }
        const res = g.resolution_m;
        if (ok) return { x: g.origin_x_m + (c + 3) * res, y: g.origin_y_m + (r + 3) * res, res };
      }
      return null;
    }"""
    )
    assert found is not None, "no free block in the map"
    return found


def _screen(page: Any, x: float, y: float) -> tuple[float, float]:
    sx, sy = page.evaluate(
        """([x, y]) => { const v = window.amr.view; const [sx, sy] = v.toScreen(x, y);
        const r = v.canvas.getBoundingClientRect(); const k = r.width / v.canvas.width;
        return [r.left + sx * k, r.top + sy * k]; }""",
        [x, y],
    )
    return float(sx), float(sy)


def _cell(page: Any, x: float, y: float) -> int:
    v: int = page.evaluate("([x, y]) => window.amr.view.cellAt(x, y)", [x, y])
    return v


def _pgm_value(pgm: bytes, yaml_text: str, x: float, y: float) -> int:
    m = re.match(rb"P5\s+(?:#[^\n]*\n\s*)*(\d+)\s+(\d+)\s+(\d+)\s", pgm)
    assert m, pgm[:40]
    w, h = int(m.group(1)), int(m.group(2))
    pixels = pgm[m.end() :]
    res = float(re.search(r"resolution:\s*([-\d.e]+)", yaml_text).group(1))  # type: ignore[union-attr]
    origin = re.search(r"origin:\s*\[\s*([-\d.e]+),\s*([-\d.e]+)", yaml_text)
    assert origin
    col = int((x - float(origin.group(1))) // res)
    row = int((y - float(origin.group(2))) // res)
    return pixels[(h - 1 - row) * w + col]  # PGM row 0 is the map's top


def test_edit_persists_downloads_and_undo_redo_revert(
    browser: Any, console: Console, errors: list[str]
) -> None:
    page = open_console(browser, console, OPERATOR, errors)
    try:
        page.uncheck("#follow")
        page.evaluate("window.amr.view.scale = 120; window.amr.view.dirty = true")
        b = _free_block(page)
        page.evaluate(f"window.amr.view.centre = {{x: {b['x']}, y: {b['y']}}}; window.amr.view.dirty = true")
        page.select_option("#tool", "rect")
        page.select_option("#cell-value", "occupied")
        half = 2 * b["res"]
        x0, y0 = _screen(page, b["x"] - half, b["y"] - half)
        x1, y1 = _screen(page, b["x"] + half, b["y"] + half)
        page.mouse.move(x0, y0)
        page.mouse.down()
        page.mouse.move(x1, y1, steps=4)
        page.mouse.up()
        probe = f"window.amr.view.cellAt({b['x']}, {b['y']})"
        page.wait_for_function(f"{probe} === 100", timeout=WAIT_MS)  # streamed back as tiles
        page.wait_for_selector("#revisions li[data-revision]")
        shot(page, "revision")
        page.reload()
        wait_online(page)
        assert _cell(page, b["x"], b["y"]) == 100  # still there after a reload
        pgm = page.request.get(f"{console.base}/api/map.pgm").body()
        yaml_text = page.request.get(f"{console.base}/api/map.yaml").text()
        assert _pgm_value(pgm, yaml_text, b["x"], b["y"]) == 0  # occupied in the download
        page.click("#undo")
        page.wait_for_function(f"{probe} !== 100", timeout=WAIT_MS)
        page.click("#redo")
        page.wait_for_function(f"{probe} === 100", timeout=WAIT_MS)
        rev = page.get_attribute("#revisions li[data-revision]", "data-revision")
        # the list re-renders after the redo; its button says "revert" once it has
        page.click(f"#revisions li[data-revision='{rev}']:not(.reverted) button:text('revert')")
        page.wait_for_function(f"{probe} !== 100", timeout=WAIT_MS)
        page.wait_for_selector(f"#revisions li.reverted[data-revision='{rev}']")
        pgm = page.request.get(f"{console.base}/api/map.pgm").body()
        assert _pgm_value(pgm, yaml_text, b["x"], b["y"]) != 0
    finally:
        page.context.close()
    assert not errors


def test_viewer_sees_no_drive_controls_and_is_refused(
    browser: Any, console: Console, errors: list[str]
) -> None:
    page = open_console(browser, console, VIEWER, errors)
    try:
        page.wait_for_function("window.amr.state.role === 'viewer'")
        for sel in ("#drive-panel", "#arms-panel", "#take-lease", "#estop-reset", "#upload-form", ".editor"):
            assert not page.is_visible(sel), sel
        assert page.is_visible("#estop") and page.is_visible("#viewer-note")
        shot(page, "viewer")
        page.evaluate(
            "window.amr.conn.send({type: 'Drive', seq: 1, deadman: true, linear_mps: 0.2, angular_radps: 0})"
        )
        page.wait_for_function(EVENTS_MENTION_DRIVE, timeout=WAIT_MS)
        tracks_stopped(page)
        handled = page.evaluate("Object.keys(window.amr.state.handled)")
        for t in (
            "Hello",
            "LeaseState",
            "Pose",
            "Telemetry",
            "SafetyState",
            "MapInfo",
            "MapSnapshot",
            "Error",
        ):
            assert t in handled, t
    finally:
        page.context.close()
    assert not errors


def test_reconnecting_never_resumes_motion(browser: Any, console: Console, errors: list[str]) -> None:
    page = open_console(browser, console, OPERATOR, errors)
    try:
        take_lease(page)
        drive_until(page, "window.amr.state.telemetry && window.amr.state.telemetry.left_cmd_mps > 0")
        version = page.evaluate("window.amr.view.grid.version")
        page.evaluate("window.__hellos = window.amr.state.handled.Hello; window.amr.conn.ws.close()")
        page.wait_for_function(
            "window.amr.state.handled.Hello > window.__hellos && window.amr.state.connected", timeout=WAIT_MS
        )
        assert page.evaluate("window.amr.view.grid.version") >= version
        if not page.is_visible("#drive-panel"):
            take_lease(page)  # the lease went with the old socket; take it again
        # Space and W are still held down, yet nothing drives until a fresh press.
        start = page.evaluate("window.amr.teleop.ticks")
        page.wait_for_function(f"window.amr.teleop.ticks > {start + 8}", timeout=WAIT_MS)
        tracks_stopped(page)
        assert "stopped" in page.text_content("#teleop-state")
        page.keyboard.up("Space")
        page.keyboard.up("KeyW")
        drive_until(page, "window.amr.state.telemetry.left_cmd_mps > 0")  # fresh presses drive again
        release(page)
        tracks_stopped(page)
    finally:
        page.context.close()
    assert not errors


def test_take_over_between_two_operators(browser: Any, console: Console, errors: list[str]) -> None:
    first = open_console(browser, console, OPERATOR, errors)
    second = open_console(browser, console, OPERATOR, errors)
    try:
        take_lease(first)
        second.wait_for_function("document.getElementById('lease').textContent.includes('olga')")
        assert "this tab" not in second.text_content("#lease")
        assert second.text_content("#take-lease") == "Take over" and not second.is_visible("#drive-panel")
        take_lease(second)
        first.wait_for_selector("#drive-panel", state="hidden", timeout=WAIT_MS)
        assert first.is_visible("#take-lease") and "this tab" in second.text_content("#lease")
        second.click("#release-lease")
        first.wait_for_function("document.getElementById('lease').textContent === 'lease: free'")
        assert first.text_content("#take-lease") == "Take control"
    finally:
        first.context.close()
        second.context.close()
    assert not errors


def test_camera_selector_and_arm_preset(browser: Any, console: Console, errors: list[str]) -> None:
    page = open_console(browser, console, OPERATOR, errors)
    try:
        take_lease(page)
        page.click("[data-camera='2']")
        page.wait_for_function("window.amr.state.telemetry.camera === 2", timeout=WAIT_MS)
        page.wait_for_selector("[data-camera='2'].active")
        assert page.text_content("#t-camera") == "2"
        page.click("[data-camera='1']")
        page.wait_for_function("window.amr.state.telemetry.camera === 1", timeout=WAIT_MS)
        front = page.evaluate("window.amr.state.telemetry.front_arm_rad")
        # Arm buttons are hold-to-run: the arm moves while the button is held down.
        box = page.locator("[data-preset='stairs_up']").bounding_box()
        page.mouse.move(box["x"] + 5, box["y"] + 5)
        page.mouse.down()
        page.wait_for_function(
            f"Math.abs(window.amr.state.telemetry.front_arm_rad - {front}) > 0.05", timeout=WAIT_MS
        )
        page.mouse.up()
        moved = page.evaluate("window.amr.state.telemetry.front_arm_rad")
        assert page.evaluate("window.amr.teleop.armHold") is None  # let go: the release went out
        page.click("[data-preset='flat']")
        assert abs(moved - front) > 0.05
        release(page)
    finally:
        page.context.close()
    assert not errors


def test_map_upload_takes_a_downloaded_zip_and_explains_a_bad_file(
    browser: Any, console: Console, errors: list[str], tmp_path: Path
) -> None:
    page = open_console(browser, console, OPERATOR, errors)
    try:
        good = tmp_path / "map.zip"
        good.write_bytes(page.request.get(f"{console.base}/api/map.zip").body())
        bad = tmp_path / "notes.zip"
        bad.write_text("this is not a zip")
        page.set_input_files("#upload-file", str(bad))
        page.click("#upload-form button")
        page.wait_for_function(
            "document.getElementById('upload-status').textContent.startsWith('upload refused')"
        )
        assert len(page.text_content("#upload-status")) > len("upload refused: ")
        page.click("#save-map")
        page.wait_for_function(
            "/^map (saved to|unchanged)/.test(document.getElementById('upload-status').textContent)",
            timeout=WAIT_MS,
        )
        page.set_input_files("#upload-file", str(good))
        page.click("#upload-form button")
        page.wait_for_function(
            "document.getElementById('upload-status').textContent === 'uploaded map.zip'", timeout=WAIT_MS
        )
        wait_online(page)
    finally:
        page.context.close()
    assert not errors


def _viser_page(r: Any) -> bool:
    return bool(r.request.resource_type == "document" and "/viser/?" in r.url)


def test_3d_view_is_embedded_through_the_authenticated_proxy(
    browser: Any, console: Console, errors: list[str]
) -> None:
    page = open_console(browser, console, OPERATOR, errors)
    try:
        assert page.request.get(f"{console.base}/viser/").status == 200  # with the session
        assert httpx.get(f"{console.base}/viser/", timeout=5).status_code in (401, 403)  # no session
        assert page.get_attribute("#viser", "src") is None  # not loaded until opened
        with (
            page.expect_websocket(lambda ws: "/viser" in ws.url, timeout=WAIT_MS) as sock,
            page.expect_response(_viser_page) as resp,
        ):
            page.click("#view3d summary")
        assert resp.value.status == 200
        # viser's own client talks to it through the proxied websocket
        sock.value.wait_for_event("framereceived", timeout=WAIT_MS)
    finally:
        page.context.close()
