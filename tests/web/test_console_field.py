"""The console in the field, in headless Chromium against ``serve --sim``: reached through this
machine's own LAN address (never another host) over plain HTTP and ``--tls auto``; which
browser features need the secure context HTTPS gives."""

from __future__ import annotations

import ipaddress
import re
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from cryptography import x509
from cryptography.hazmat.primitives import hashes

from server.http.tls_auto import TLS_DIR
from tests.server.http.test_netnames import lan_address
from tests.util import MS, REPO_ROOT, free_port

pytestmark = pytest.mark.browser

SERVE = [sys.executable, "-m", "server", "serve", "--sim", "--host", "0.0.0.0"]

# ---------------------------------------------------------------- the real server


def _serve(state: Path, port: int) -> tuple[subprocess.Popen[str], list[str], threading.Event]:
    proc = subprocess.Popen(
        [*SERVE, "--port", str(port), "--state-dir", str(state), "--tls", "auto"],
        cwd=REPO_ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    lines: list[str] = []
    ready = threading.Event()

    def pump() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append(line)
            if "Application startup complete" in line:
                ready.set()
        ready.set()

    threading.Thread(target=pump, daemon=True).start()
    return proc, lines, ready


def _stop(proc: subprocess.Popen[str]) -> None:
    proc.terminate()
    try:
        proc.wait(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


@pytest.fixture(scope="module")
def tls_console(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, Path, list[str]]]:
    lan = lan_address()
    if lan is None:
        pytest.skip("this machine has no non-loopback IPv4 address to reach itself through")
    state = tmp_path_factory.mktemp("state")
    port = free_port()
    proc, lines, ready = _serve(state, port)
    try:
        ready.wait(60_000 * MS)
        if proc.poll() is not None:
            pytest.fail("serve --tls auto did not start:\n" + "".join(lines)[-3000:])
        yield f"https://{lan}:{port}", state, lines
    finally:
        _stop(proc)


def test_serve_prints_urls_and_fingerprint_and_keeps_the_certificate(
    tls_console: tuple[str, Path, list[str]],
) -> None:
    base, state, lines = tls_console
    out = "".join(lines)
    lan = base.split("//")[1].rsplit(":", 1)[0]
    urls = re.findall(r"^console: (\S+)$", out, re.M)
    assert f"{base}/" in urls and any("127.0.0.1" in u for u in urls)
    assert all(u.startswith("https://") for u in urls)
    fp = re.search(r"SHA-256 fingerprint ((?:[0-9A-F]{2}:){31}[0-9A-F]{2})", out)
    assert fp is not None
    cert = x509.load_pem_x509_certificate((state / TLS_DIR / "cert.pem").read_bytes())
    assert ":".join(f"{b:02X}" for b in cert.fingerprint(hashes.SHA256())) == fp[1]
    ips = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert ipaddress.ip_address(lan) in ips.get_values_for_type(x509.IPAddress)
    # the server presents it: verifying against it (as a trusted cert) succeeds
    r = httpx.get(f"{base}/api/health", verify=str(state / TLS_DIR / "cert.pem"), timeout=5)
    assert r.status_code == 200


SECURE_FEATURES = """() => ({
    secure: window.isSecureContext,
    gamepad: typeof navigator.getGamepads === 'function',
    clipboard: !!(navigator.clipboard && navigator.clipboard.writeText),
    wakeLock: 'wakeLock' in navigator,
    randomUUID: typeof crypto.randomUUID === 'function',
    subtle: !!crypto.subtle,
    mediaDevices: !!navigator.mediaDevices,
    rtc: typeof RTCPeerConnection === 'function',
})"""


def test_console_over_tls_on_the_lan_has_a_secure_context(
    browser: Any, tls_console: tuple[str, Path, list[str]]
) -> None:
    base, _state, lines = tls_console
    from tests.web.test_console_e2e import WAIT_MS, shot

    password = re.search(r"created operator 'admin' with password: (\S+)", "".join(lines))
    assert password is not None
    ctx = browser.new_context(
        viewport={"width": 1440, "height": 900}, ignore_https_errors=True, permissions=["clipboard-read"]
    )
    ctx.grant_permissions(["clipboard-read", "clipboard-write"], origin=base)
    try:
        page = ctx.new_page()
        page.goto(f"{base}/")
        page.fill("#username", "admin")
        page.fill("#password", password[1])
        page.click("#login-button")
        page.wait_for_url(f"{base}/", timeout=WAIT_MS)
        page.wait_for_function(
            "window.amr && window.amr.state.connected && window.amr.view.grid", timeout=WAIT_MS
        )
        got = page.evaluate(SECURE_FEATURES)
        assert got == {
            "secure": True,
            "gamepad": True,
            "clipboard": True,
            "wakeLock": True,
            "randomUUID": True,
            "subtle": True,
            "mediaDevices": True,
            "rtc": True,
        }
        # the features answer, not just exist
        assert page.evaluate("navigator.getGamepads().length >= 0")
        page.evaluate("navigator.clipboard.writeText('amr-console')")
        assert page.evaluate("navigator.clipboard.readText()") == "amr-console"
        assert not page.is_visible("#secure-hint")
        shot(page, "tls-auto-lan-1440")
    finally:
        ctx.close()


def test_plain_http_on_the_lan_is_not_a_secure_context(browser: Any, tmp_path: Path) -> None:
    """What --tls auto is for: over plain http to a LAN address Chromium hides these APIs."""
    lan = lan_address()
    if lan is None:
        pytest.skip("this machine has no non-loopback IPv4 address to reach itself through")
    from fastapi import FastAPI
    from fastapi.responses import HTMLResponse

    from tests.web.conftest import BLANK, serve_in_thread

    app = FastAPI()

    @app.get("/", response_class=HTMLResponse)
    def blank() -> str:
        return BLANK

    srv = serve_in_thread(app, host=lan)
    try:
        ctx = browser.new_context()
        page = ctx.new_page()
        page.goto(f"{srv.base}/")
        got = page.evaluate(SECURE_FEATURES)
        # Found here (Chromium 156): the Gamepad API still works on plain http, while the
        # spec marks it [SecureContext] and Firefox enforces that; the rest needs HTTPS.
        assert got == {
            "secure": False,
            "gamepad": True,
            "clipboard": False,
            "wakeLock": False,
            "randomUUID": False,
            "subtle": False,
            "mediaDevices": False,
            "rtc": True,  # receive-only WebRTC does not need a secure context
        }
        ctx.close()
    finally:
        srv.stop()
