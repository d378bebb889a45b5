"""Live video in the console, end to end: headless Chromium against the server on the sim.

The server (``create_app`` with the simulated robot, its rendered cameras behind the
simulated capture device, the real PyAV capture source, aiortc) runs under a real uvicorn
on its own thread and event loop, so the tests can unplug the capture device and read the
PLC emulator's registers on that loop. Chromium receives the WebRTC video over loopback
(host candidates only, no STUN), and the tests read the frame code (capture time, camera)
that the console decodes from each displayed frame.
"""

from __future__ import annotations

import asyncio
import dataclasses
import itertools
import threading
import time
from collections.abc import Iterator
from concurrent.futures import Future
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import pytest
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect
from websockets.typing import Origin

from server.app import create_app
from server.app_state import get_state
from server.http.auth import COOKIE_NAME
from server.settings import DeviceSettings, ServerSettings, Settings, VideoSettings
from tests.server.harness import OPERATOR, VIEWER, make_users
from tests.util import MS, free_port
from tests.web.app_thread import serve_in_thread
from tests.web.test_console_e2e import SHOTS


def _sim(app: Any) -> Any:
    """The simulated robot behind a running app."""
    sim = get_state(app).need_runtime().sim
    assert sim is not None
    return sim


pytestmark = pytest.mark.browser

WAIT_MS = 20_000 * MS * 1000  # Playwright takes milliseconds; the machine is shared


@dataclass
class VideoServer:
    base: str
    app: Any
    loop: asyncio.AbstractEventLoop

    def call(self, fn: Any, *args: Any) -> Any:
        """Run ``fn(*args)`` (a coroutine function or a plain one) on the server's loop."""

        async def run() -> Any:
            out = fn(*args)
            return await out if asyncio.iscoroutine(out) else out

        fut: Future[Any] = asyncio.run_coroutine_threadsafe(run(), self.loop)
        return fut.result(timeout=10)

    def plc_camera_register(self) -> int:
        emulator = _sim(self.app).plc_emulator
        cmds = self.call(emulator.read_holding_commands)
        return int(cmds.camera)


def _serve(state: Path, **video: Any) -> Iterator[VideoServer]:
    make_users(state)
    port = free_port()
    settings = Settings(
        server=dataclasses.replace(ServerSettings(), port=port, state_dir=str(state), sim=True, viz3d=False),
        devices=DeviceSettings(video=dataclasses.replace(VideoSettings(), **video)),
    )
    app = create_app(settings)
    with serve_in_thread(app, port, "video-server") as loop:
        yield VideoServer(f"http://127.0.0.1:{port}", app, loop)


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[VideoServer]:
    yield from _serve(tmp_path_factory.mktemp("video-state"))


@pytest.fixture(scope="module")
def per_camera_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[VideoServer]:
    """The sim with three capture devices, one per camera (``wiring = "per_camera"``)."""
    yield from _serve(tmp_path_factory.mktemp("video-per-camera"), wiring="per_camera")


def open_console(
    browser: Any, server: VideoServer, who: tuple[str, str], errors: list[str], **kw: Any
) -> Any:
    init = kw.pop("init", "")
    ctx = browser.new_context(viewport=kw.pop("viewport", {"width": 1400, "height": 900}), **kw)
    if init:
        ctx.add_init_script(init)
    page = ctx.new_page()
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(f"{server.base}/login")
    page.fill("#username", who[0])
    page.fill("#password", who[1])
    page.click("#login-button")
    page.wait_for_url(f"{server.base}/", timeout=WAIT_MS)
    return page


def samples(page: Any) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = page.evaluate("window.amr.video.samples.slice()")
    return out


def wait_frames(page: Any, lane: str, n: int = 10, camera: int | None = None) -> list[dict[str, Any]]:
    """Wait until ``n`` more decoded frames arrived on ``lane`` (of ``camera``, when given)."""
    have = len(samples(page))
    cond = (
        "([have, n, lane, cam]) => { const s = window.amr.video.samples.slice(have);"
        " return s.filter((x) => x.lane === lane && (cam === null || x.camera === cam)).length >= n; }"
    )
    page.wait_for_function(cond, arg=[have, n, lane, camera], timeout=WAIT_MS)
    return [s for s in samples(page)[have:] if s["lane"] == lane]


def picture(page: Any) -> list[int]:
    """A coarse grey thumbnail (32x24) of the displayed picture, without the code corner."""
    js = """() => {
      const v = window.amr.video;
      const src = v.lane === 'jpeg' ? v.jpegCanvas : v.video;
      const c = document.createElement('canvas'); c.width = 32; c.height = 24;
      const g = c.getContext('2d');
      g.drawImage(src, 0, 60, 640, 420, 0, 0, 32, 24);
      const d = g.getImageData(0, 0, 32, 24).data; const out = [];
      for (let i = 0; i < d.length; i += 4) out.push(Math.round((d[i] + d[i+1] + d[i+2]) / 3));
      return out; }"""
    out: list[int] = page.evaluate(js)
    return out


def shot(page: Any, name: str) -> None:
    SHOTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(SHOTS / f"{name}.png"))


def wait_register(server: VideoServer, camera: int) -> None:
    deadline = time.monotonic() + WAIT_MS / 1000
    while server.plc_camera_register() != camera:
        if time.monotonic() > deadline:
            pytest.fail(f"the PLC camera register never became {camera}")
        threading.Event().wait(50 * MS)


def test_webrtc_frames_advance_and_cameras_switch(browser: Any, server: VideoServer) -> None:
    errors: list[str] = []
    page = open_console(browser, server, OPERATOR, errors)
    try:
        got = wait_frames(page, "webrtc", 15, camera=1)
        assert all(s["camera"] == 1 for s in got)
        # The capture times read from the picture advance: each frame shown is a newer one
        # (at most 2^32 ms wrap, not within a test), and the latency stays bounded.
        stamps = [s["stamp_ms"] for s in got]
        assert all(b > a for a, b in itertools.pairwise(stamps)), stamps
        assert stamps[-1] - stamps[0] >= 300  # 15 frames at up to 15 fps: about a second
        codes = page.evaluate("window.amr.video.lastCode")
        assert codes["camera"] == 1
        assert max(s["latency_ms"] for s in got) < 5000
        first = picture(page)
        page.click("#take-lease")
        page.wait_for_selector("#drive-panel", state="visible", timeout=WAIT_MS)
        page.locator("body").press("2")  # the key 2 selects camera 2
        wait_register(server, 2)
        wait_frames(page, "webrtc", 5, camera=2)
        page.wait_for_function("document.getElementById('video-camera').textContent === '2'", timeout=WAIT_MS)
        second = picture(page)
        assert sum(abs(a - b) for a, b in zip(first, second, strict=True)) / len(first) > 8
        page.click("#video-panel [data-camera='3']")  # the panel's button selects camera 3
        wait_register(server, 3)
        wait_frames(page, "webrtc", 5, camera=3)
        shot(page, "video-desktop-camera3")
        # The panel shows the received bitrate, picture size and frame rate (they adapt).
        page.wait_for_function(
            "/^\\d+ kbit\\/s, \\d+x\\d+, \\d+ fps$/.test(document.getElementById('video-rate').textContent)",
            timeout=WAIT_MS,
        )
        assert page.text_content("#video-lane") == "WebRTC VP8"
        assert page.is_hidden("#video-stale")
        page.click("#video-panel [data-camera='1']")
        wait_register(server, 1)
        page.click("#release-lease")
    finally:
        page.context.close()
    assert not errors


@pytest.mark.parametrize(("name", "width", "height"), [("phone", 390, 844), ("tablet", 820, 1180)])
def test_viewer_watches_on_a_phone_and_a_tablet(
    browser: Any, server: VideoServer, name: str, width: int, height: int
) -> None:
    errors: list[str] = []
    viewport = {"width": width, "height": height}
    page = open_console(browser, server, VIEWER, errors, viewport=viewport, is_mobile=True, has_touch=True)
    try:
        wait_frames(page, "webrtc", 5)
        box = page.locator("#video-stage").bounding_box()
        assert box is not None and box["width"] >= width - 60  # full width in one column
        assert abs(box["height"] - box["width"] * 3 / 4) < 2  # the 4:3 picture, not squashed
        for n in ("1", "2", "3"):
            b = page.locator(f"#video-panel [data-camera='{n}']").bounding_box()
            assert b is not None and b["height"] >= 30  # big enough to tap
        shot(page, f"video-{name}-viewer")
    finally:
        page.context.close()
    assert not errors


def test_forced_fallback_delivers_jpeg_frames_over_the_websocket(browser: Any, server: VideoServer) -> None:
    errors: list[str] = []
    # A browser (or network) where WebRTC cannot work at all.
    page = open_console(browser, server, OPERATOR, errors, init="delete window.RTCPeerConnection;")
    try:
        got = wait_frames(page, "jpeg", 6)
        assert all(s["camera"] in (1, 2, 3) for s in got)
        assert "JPEG lane" in (page.text_content("#video-lane") or "")
        page.wait_for_function(
            "/^\\d+ kbit\\/s, \\d+x\\d+, \\d+ fps$/.test(document.getElementById('video-rate').textContent)",
            timeout=WAIT_MS,
        )
        ts = [s["t"] for s in got]
        # Capped at jpeg_fps (5/s): no two frames closer than ~1/5 s apart on average.
        assert (ts[-1] - ts[0]) / (len(ts) - 1) > 150
        shot(page, "video-jpeg-lane")
    finally:
        page.context.close()
    assert not errors


def test_signalling_is_refused_without_a_session_or_from_a_foreign_origin(server: VideoServer) -> None:
    with httpx.Client(base_url=server.base, headers={"Origin": server.base}, timeout=5) as c:
        r = c.post("/api/login", json={"username": OPERATOR[0], "password": OPERATOR[1]})
        assert r.status_code == 200
        cookie = c.cookies.get(COOKIE_NAME)
    url = f"ws{server.base[4:]}/ws"
    with pytest.raises(InvalidStatus) as no_session:
        connect(url, origin=Origin(server.base)).close()
    assert no_session.value.response.status_code == 403
    with pytest.raises(InvalidStatus) as foreign:
        connect(
            url,
            origin=Origin("http://evil.example"),
            additional_headers={"Cookie": f"{COOKIE_NAME}={cookie}"},
        )
    assert foreign.value.response.status_code == 403


def test_unplugged_camera_shows_a_fault_and_the_stream_resumes(browser: Any, server: VideoServer) -> None:
    errors: list[str] = []
    page = open_console(browser, server, OPERATOR, errors)
    try:
        wait_frames(page, "webrtc", 5)
        server.call(_sim(server.app).faults.drop_camera)
        page.wait_for_selector("#video-stale", state="visible", timeout=WAIT_MS)
        page.wait_for_function(
            "document.getElementById('video-device').textContent.includes('faulted')", timeout=WAIT_MS
        )
        page.wait_for_function(
            "document.getElementById('devices').textContent.includes('video')", timeout=WAIT_MS
        )
        assert "VIDEO STALE" in (page.text_content("#video-stale") or "")
        shot(page, "video-device-unplugged")
        server.call(_sim(server.app).faults.restore_camera)
        wait_frames(page, "webrtc", 10)
        page.wait_for_selector("#video-stale", state="hidden", timeout=WAIT_MS)
        page.wait_for_function(
            "!document.getElementById('video-device').textContent.includes('faulted')", timeout=WAIT_MS
        )
    finally:
        page.context.close()
    assert not errors


def test_per_camera_switching_switches_the_capture_device_and_writes_the_register(
    browser: Any, per_camera_server: VideoServer
) -> None:
    server = per_camera_server
    video = get_state(server.app).need_runtime().video
    assert video is not None
    errors: list[str] = []
    page = open_console(browser, server, OPERATOR, errors)
    try:
        got = wait_frames(page, "webrtc", 10, camera=1)
        assert all(s["camera"] == 1 for s in got)
        page.wait_for_function(
            "document.getElementById('video-device').textContent.startsWith('per_camera')", timeout=WAIT_MS
        )
        first_device = server.call(lambda: video.device.url)
        first = picture(page)
        page.click("#take-lease")
        page.wait_for_selector("#drive-panel", state="visible", timeout=WAIT_MS)
        for n, how in ((2, "key"), (3, "button"), (1, "key")):
            if how == "key":
                page.locator("body").press(str(n))
            else:
                page.click(f"#video-panel [data-camera='{n}']")
            wait_register(server, n)  # the PLC register is written...
            # ...and the picture comes from camera n's own capture device: its frame code
            # says n (each device renders only its own mount).
            shown = wait_frames(page, "webrtc", 5, camera=n)
            assert shown
            device = server.call(lambda: video.device.url)
            assert (device == first_device) == (n == 1)
            if n == 2:
                assert sum(abs(a - b) for a, b in zip(first, picture(page), strict=True)) / len(first) > 8
                shot(page, "video-per-camera-2")
        assert len({server.call(lambda i=i: video.devices[i].url) for i in range(3)}) == 3
        page.click("#release-lease")
    finally:
        page.context.close()
    assert not errors
