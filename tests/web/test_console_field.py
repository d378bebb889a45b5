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

SERVE = [sys.executable, "-m", "server", "serve", "--sim", "--host"]

# ---------------------------------------------------------------- the real server


def _serve(
    state: Path, port: int, host: str = "0.0.0.0", tls: bool = True
) -> tuple[subprocess.Popen[str], list[str], threading.Event]:
    proc = subprocess.Popen(
        [*SERVE, host, "--port", str(port), "--state-dir", str(state), *(["--tls", "auto"] if tls else [])],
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
            # uvicorn logs "startup complete" before it binds; "running on" comes after the bind
            if "Uvicorn running on" in line:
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


# ---------------------------------------------------------------- link loss and restart


def _passwd(state: Path, user: str, pw: str) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "server", "passwd", user, "--role", "operator", "--state-dir", str(state)],
        input=pw + "\n",
        capture_output=True,
        text=True,
        cwd=REPO_ROOT,
        timeout=60,
        check=False,
    )
    assert done.returncode == 0, done.stderr


def _serve_plain(state: Path, port: int) -> tuple[subprocess.Popen[str], list[str], threading.Event]:
    return _serve(state, port, host="127.0.0.1", tls=False)


def test_link_loss_is_shown_and_a_restart_keeps_the_login(browser: Any, tmp_path: Path) -> None:
    import time

    from tests.web.test_console_e2e import WAIT_MS, shot

    state = tmp_path / "state"
    _passwd(state, "olga", "operator-password")
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    proc, lines, ready = _serve_plain(state, port)
    ctx = browser.new_context(viewport={"width": 1440, "height": 900})
    try:
        assert ready.wait(60_000 * MS) and proc.poll() is None, "".join(lines)[-2000:]
        page = ctx.new_page()
        page.goto(f"{base}/")
        page.fill("#username", "olga")
        page.fill("#password", "operator-password")
        page.click("#login-button")
        page.wait_for_url(f"{base}/", timeout=WAIT_MS)
        page.wait_for_function(
            "window.amr && window.amr.state.connected && window.amr.view.grid && window.amr.state.pose",
            timeout=WAIT_MS,
        )
        assert page.is_hidden("#link-banner")
        _stop(proc)  # the robot server goes away
        page.wait_for_function("!window.amr.state.connected", timeout=WAIT_MS)
        page.wait_for_function(
            "document.querySelector('[data-age-for=telemetry]').textContent.match(/^[1-9][0-9.]* s old$/)",
            timeout=WAIT_MS,
        )
        assert page.get_attribute("#link-banner", "data-kind") == "lost"
        assert page.text_content("#link-banner-title").startswith("Link to the robot lost ")
        assert page.is_visible("#estop-note") and "stops by itself" in page.text_content("#estop-note")
        stale = page.evaluate("[...document.querySelectorAll('.stale')].map((e) => e.dataset.topic).sort()")
        assert stale == ["devices", "pose", "telemetry"]
        assert page.text_content("#lease") == "lease: unknown (offline)"
        shot(page, "link-lost-1440")
        # pressing E-STOP now says why it cannot be sent and that the robot stopped anyway
        page.click("#estop")
        page.wait_for_function(
            "document.getElementById('toast').textContent.includes('stops by itself')", timeout=WAIT_MS
        )
        snapshots = page.evaluate("window.amr.state.handled.MapSnapshot")
        t0 = time.monotonic()
        proc, lines, ready = _serve_plain(state, port)  # restart: same state dir, same port
        ready_at: list[float] = []
        threading.Thread(
            target=lambda: ready.wait(60_000 * MS) and ready_at.append(time.monotonic()), daemon=True
        ).start()
        page.wait_for_function(
            f"window.amr.state.connected && window.amr.state.handled.MapSnapshot > {snapshots}",
            timeout=WAIT_MS * 4,
        )
        restart_to_live_s = time.monotonic() - t0
        assert ready.wait(60_000 * MS)
        assert page.url == f"{base}/"  # no login page
        # Until the first pose/telemetry after the restart arrives those panels are honestly
        # stale (the banner says so first); then the restart note shows.
        page.wait_for_function(
            "document.getElementById('link-banner').dataset.kind === 'info'", timeout=WAIT_MS
        )
        assert (
            page.text_content("#link-banner-title") == "Robot server restarted: reconnected, still logged in."
        )
        assert page.evaluate("document.querySelectorAll('.stale').length") == 0 or page.wait_for_function(
            "document.querySelectorAll('.stale').length === 0", timeout=WAIT_MS
        )
        shot(page, "server-restarted-1440")
        up_s = ready_at[0] - t0 if ready_at else float("nan")
        print(f"restart: server up after {up_s:.1f} s, console live after {restart_to_live_s:.1f} s")
    finally:
        ctx.close()
        _stop(proc)


LINKWATCH = """async () => {
  document.body.innerHTML = `
    <div id="link-banner" hidden><strong id="link-banner-title"></strong>
      <span id="link-banner-detail"></span><span id="estop-note"></span></div>
    <section id="t" data-topic="telemetry"><span data-age-for="telemetry"></span></section>
    <section id="p" data-topic="pose"><span data-age-for="pose"></span></section>`;
  const { LinkWatch } = await import('/js/field.js');
  let now = 0;
  const w = new LinkWatch(document, () => now);
  const snap = () => ({
    banner: (($) => ($.hidden ? null : $.dataset.kind))(document.getElementById('link-banner')),
    title: document.getElementById('link-banner-title').textContent,
    staleT: document.getElementById('t').classList.contains('stale'),
    staleP: document.getElementById('p').classList.contains('stale'),
    ageP: document.querySelector('[data-age-for=pose]').textContent,
    note: !document.getElementById('estop-note').hidden,
  });
  const out = {};
  w.setConnected(true); w.touch('telemetry'); w.touch('pose'); w.touch('devices'); w.render();
  out.fresh = snap();
  now = 3000; w.touch('telemetry'); w.touch('devices'); w.render();  // pose silent for 3 s
  out.onePose = snap();
  now = 3500; w.touch('pose'); w.render();
  out.back = snap();
  now = 4000; w.setConnected(false); now = 16000; w.render();
  out.lost = snap();
  return out;
}"""


def test_a_single_silent_topic_greys_only_its_panel(browser: Any, static_site: str) -> None:
    ctx = browser.new_context()
    try:
        page = ctx.new_page()
        page.goto(f"{static_site}/__blank")
        r = page.evaluate(LINKWATCH)
    finally:
        ctx.close()
    assert r["fresh"] == {
        "banner": None,
        "title": "",
        "staleT": False,
        "staleP": False,
        "ageP": "",
        "note": False,
    }
    one = r["onePose"]
    assert one["banner"] == "stale" and one["title"] == "No pose data for 3.0 s."
    assert one["staleP"] and not one["staleT"] and one["ageP"] == "3.0 s old" and not one["note"]
    assert r["back"]["banner"] is None and not r["back"]["staleP"]
    lost = r["lost"]
    # the age counts from the last data (3.5 s: 12.5 s, shown whole past 10 s), not from the close
    assert lost["banner"] == "lost" and lost["title"] == "Link to the robot lost 13 s ago."
    assert lost["staleT"] and lost["staleP"] and lost["ageP"] == "13 s old" and lost["note"]
