"""Benchmark figures of the console in the field (``amr-console bench --only console``).

A real ``serve --sim`` child process and headless Chromium (Debian's ``/usr/bin/chromium``
through Playwright) on loopback, logged in once (the session cookie is put in each fresh
browser context, so every run is a cold-cache page load of a logged-in user):

* ``console_page_load_to_live_map_ms_desktop`` / ``_phone``: from the start of the
  navigation to ``/`` (``performance.now()`` origin) until the console is connected and has
  drawn the map snapshot and a pose; p50 and max over the runs (10, 3 quick). Desktop is
  1440x900; phone is 390x844 at 3 device px per CSS px, mobile with touch.
* ``console_ws_bytes_per_s_one_viewer``: bytes one desktop console receives on ``/ws``
  (every frame's payload: telemetry, pose, scans, map tiles, events) while the sim maps and
  nobody drives, over 20 s (5 s quick). The camera goes over WebRTC (UDP), not counted here
  (``video_webrtc_*`` in the video section; about 500 kbit/s at the encoder's default).
* ``console_restart_to_live_s``: the server process stopped and started again on the same
  state dir and port, from the new start to the open console being connected again with a
  fresh map snapshot, without a new login (the bench fails if the page went to the login);
  ``console_restart_server_up_s`` is the part until uvicorn listens.
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import httpx

from server.bench.inputs import with_inputs
from server.errors import BenchError

CHROMIUM = "/usr/bin/chromium"
SERVE = [sys.executable, "-m", "server", "serve", "--sim", "--host", "127.0.0.1"]
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--no-first-run", "--disable-background-networking"]
USER = ("bench", "bench-password-1")
LIVE = "window.amr && window.amr.state.connected && window.amr.view.grid && window.amr.state.pose"
DESKTOP: dict[str, Any] = {"viewport": {"width": 1440, "height": 900}, "device_scale_factor": 1}
PHONE: dict[str, Any] = {
    "viewport": {"width": 390, "height": 844},
    "device_scale_factor": 3,
    "is_mobile": True,
    "has_touch": True,
}


class _Serve:
    """``serve --sim`` as a child process; ``up`` is set once uvicorn listens."""

    def __init__(self, state: Path, port: int) -> None:
        self.proc = subprocess.Popen(
            [*SERVE, "--port", str(port), "--state-dir", str(state)],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        self.up = threading.Event()
        self.up_at: float | None = None
        self.lines: list[str] = []
        threading.Thread(target=self._pump, daemon=True).start()

    def _pump(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line)
            if "Uvicorn running on" in line and not self.up.is_set():
                self.up_at = time.monotonic()
                self.up.set()
        self.up.set()

    def wait_up(self, timeout_s: float = 120.0) -> None:
        if not self.up.wait(timeout_s) or self.proc.poll() is not None:
            raise BenchError("serve --sim did not start:\n" + "".join(self.lines)[-2000:])

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _pct(values: list[float]) -> dict[str, float]:
    return {"p50": round(statistics.median(values), 1), "max": round(max(values), 1), "runs": len(values)}


def _load_to_live(browser: Any, base: str, cookie: dict[str, Any], device: dict[str, Any]) -> float:
    ctx = browser.new_context(**device)
    ctx.add_cookies([cookie])
    try:
        page = ctx.new_page()
        page.goto(f"{base}/")
        page.wait_for_function(LIVE, timeout=120_000)
        if not page.url.endswith("/"):
            raise BenchError(f"the console went to {page.url}")
        return float(page.evaluate("performance.now()"))
    finally:
        ctx.close()


class _WsCounter:
    """Counts the payload bytes of every frame the page receives on ``/ws`` while ``on``."""

    def __init__(self, page: Any) -> None:
        self.bytes = 0
        self.on = False
        page.on("websocket", self._socket)

    def _socket(self, ws: Any) -> None:
        if ws.url.endswith("/ws"):
            ws.on("framereceived", self._frame)

    def _frame(self, payload: str | bytes) -> None:
        if self.on:
            self.bytes += len(payload.encode() if isinstance(payload, str) else payload)

    def per_second(self, page: Any, seconds: float) -> float:
        self.bytes, self.on = 0, True
        start = time.monotonic()
        page.wait_for_timeout(seconds * 1000)
        self.on = False
        return self.bytes / (time.monotonic() - start)


def _measure(quick: bool) -> dict[str, Any]:
    try:
        from playwright.sync_api import sync_playwright
    except ImportError as exc:
        raise BenchError(
            "the console bench needs Playwright (pip install -e .[test]) and Debian's chromium"
        ) from exc
    from server.app import USERS_FILE
    from server.http.auth import COOKIE_NAME, UserStore

    runs = 3 if quick else 10
    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="amr-bench-console-") as tmp:
        state = Path(tmp)
        UserStore(state / USERS_FILE).set_user(*USER, "operator")
        port = _free_port()
        base = f"http://127.0.0.1:{port}"
        server = _Serve(state, port)
        try:
            server.wait_up()
            r = httpx.post(
                f"{base}/api/login", json={"username": USER[0], "password": USER[1]}, headers={"Origin": base}
            )
            if r.status_code != 200:
                raise BenchError(f"login failed: {r.status_code} {r.text[:200]}")
            cookie: Any = {"name": COOKIE_NAME, "value": r.cookies[COOKIE_NAME], "url": base}
            with sync_playwright() as p:
                browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
                try:
                    _load_to_live(browser, base, cookie, DESKTOP)  # warm up the server's caches once
                    for name, device in (("desktop", DESKTOP), ("phone", PHONE)):
                        times = [_load_to_live(browser, base, cookie, device) for _ in range(runs)]
                        out[f"console_page_load_to_live_map_ms_{name}"] = _pct(times)
                    ctx = browser.new_context(**DESKTOP)
                    ctx.add_cookies([cookie])
                    page = ctx.new_page()
                    counter = _WsCounter(page)
                    page.goto(f"{base}/")
                    page.wait_for_function(LIVE, timeout=120_000)
                    rate = counter.per_second(page, 5.0 if quick else 20.0)
                    out["console_ws_bytes_per_s_one_viewer"] = round(rate)
                    before = int(page.evaluate("window.amr.state.handled.MapSnapshot"))
                    server.stop()
                    page.wait_for_function("!window.amr.state.connected", timeout=60_000)
                    t0 = time.monotonic()
                    server = _Serve(state, port)
                    page.wait_for_function(
                        f"window.amr.state.connected && window.amr.state.handled.MapSnapshot > {before}",
                        timeout=180_000,
                    )
                    live_s = time.monotonic() - t0
                    if not page.url.endswith("/"):
                        raise BenchError(f"after the restart the console went to {page.url}")
                    server.wait_up()
                    assert server.up_at is not None
                    out["console_restart_to_live_s"] = round(live_s, 2)
                    out["console_restart_server_up_s"] = round(server.up_at - t0, 2)
                    ctx.close()
                finally:
                    browser.close()
        finally:
            server.stop()
    return out


def run(quick: bool) -> dict[str, Any]:
    figures = _measure(quick)
    figures["console_bench_load_avg_1min"] = round(os.getloadavg()[0], 2)
    return with_inputs(
        "console",
        figures,
        {
            "console_page_load_to_live_map_ms_*": "serve --sim child process, headless Chromium on loopback, "
            "a fresh context with the session cookie per run (cold cache); navigation start -> connected "
            "with the map snapshot drawn and a pose; desktop 1440x900, phone 390x844 x3 mobile touch",
            "console_ws_bytes_per_s_one_viewer": "payload bytes of every /ws frame one desktop console "
            "receives while the sim maps, nobody driving; video (WebRTC) not included",
            "console_restart_*": "SIGTERM to the server, the same state dir and port started again; to the "
            "open console connected with a fresh snapshot and no login page (server up: uvicorn listening)",
            "console_bench_load_avg_1min": "os.getloadavg() after the runs (other work shares the cores)",
        },
    )
