"""Benchmark figures of the live video (``run(quick) -> dict``, ``amr-console bench --only video``).

* ``video_vp8_encode_cpu_share_of_core``: CPU time of what one WebRTC viewer costs the
  server per frame (the track's rgb24 -> yuv420p conversion and aiortc's VP8 encoder at its
  default 500 kbit/s), times 15 frames per second, as a share of one core. Measured with
  the thread's CPU clock on rendered 640x480 sim frames of a moving robot.
* ``video_render_ms_p50``: one 640x480 sim camera frame (``sim.camera``).
* ``video_webrtc_glass_to_glass_ms_p50/p99``, ``video_jpeg_glass_to_glass_ms_p50/p99``: the
  server on the sim (rendered camera -> simulated capture device -> PyAV -> WebRTC or the
  JPEG lane) and headless Chromium on loopback; for each frame the console shows, the frame
  code read from the displayed picture (``requestVideoFrameCallback`` + canvas) gives the
  capture time, compared with the wall clock at display. Both ends share the clock.
* ``video_time_to_first_frame_ms``: from the start of the console page's navigation (after
  logging in) to the first decoded frame on the glass (WebRTC).

* ``video_weaklink_*``: the same WebRTC path with the media through an impairing UDP relay
  (``server.bench.weaklink``: 1 Mbit/s, 100 ms one way, 2 % loss each way, 64 kB queue) for
  60 s (15 s quick): glass-to-glass p50/p99 over the whole run and p50 of its first and last
  thirds (bounded, or growing?), frames shown per second, datagrams the relay dropped. The
  signalling websocket is not impaired.
* ``video_slowlink_*``: the same at 300 kbit/s for 30 s (10 s quick), a link slower than
  the full picture needs: the figures above plus the picture sizes shown (the adaptation).
* ``video_weak_tcp_jpeg_*``: the JPEG lane with the whole console (HTTP and the websocket:
  the video and everything else the console streams) through the shaping TCP proxy
  (``server.bench.weaklink.ShapingTcpProxy``: 1 Mbit/s, 100 ms one way, 2 % of segments
  stalled one round trip as TCP's retransmissions do, 64 kB link queue) for 60 s (15 s
  quick): the same latency figures, frames shown per second, the picture sizes shown, and
  what the proxy did (bytes, stalls, seconds it held the server back).
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import fractions
import statistics
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from server.bench.video_breakdown import EncoderTimer, breakdown
from server.errors import BenchError

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--no-first-run", "--disable-background-networking"]
USER = ("bench", "bench-password-1")


def _pct(values: list[float], q: float) -> float:
    return round(float(np.percentile(np.asarray(values), q)), 1)


def _encode_cpu(quick: bool) -> dict[str, Any]:
    import av
    from aiortc.codecs.vpx import Vp8Encoder

    from mapping.types import Pose2D
    from sim.camera import CameraRenderer, draw_code
    from sim.world import corridor_office_world

    renderer = CameraRenderer(corridor_office_world())
    n = 45 if quick else 300
    frames = []
    render_ms = []
    for i in range(n):
        t0 = time.perf_counter()
        img = renderer.render(Pose2D(2.0 + 0.03 * i, 2.2, 0.01 * i), 1)
        render_ms.append((time.perf_counter() - t0) * 1e3)
        draw_code(img, i * 67, 1)
        frames.append(av.VideoFrame.from_ndarray(img, format="rgb24"))
    encoder = Vp8Encoder()
    cpu = 0.0
    size = 0
    for i, f in enumerate(frames):
        t0 = time.thread_time()
        yuv = f.reformat(format="yuv420p")
        yuv.pts = i * 6000
        yuv.time_base = fractions.Fraction(1, 90000)
        payloads, _ = encoder.encode(yuv, force_keyframe=i == 0)
        cpu += time.thread_time() - t0
        size += sum(len(p) for p in payloads)
    per_frame_s = cpu / n
    return {
        "video_vp8_encode_ms_per_frame": round(per_frame_s * 1e3, 2),
        "video_vp8_encode_cpu_share_of_core": round(per_frame_s * 15.0, 3),
        "video_vp8_bitrate_kbps_at_15fps": round(size * 8 / (n / 15.0) / 1e3, 1),
        "video_render_ms_p50": round(statistics.median(render_ms), 2),
    }


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _start_server(state: Path, port: int, origins: tuple[str, ...] = ()) -> tuple[str, Any, threading.Thread]:
    import uvicorn

    from server.app import USERS_FILE, create_app
    from server.http.auth import UserStore
    from server.settings import AuthSettings, ServerSettings, Settings

    UserStore(state / USERS_FILE).set_user(*USER, "operator")
    own = (f"http://127.0.0.1:{port}", f"http://localhost:{port}")
    auth = dataclasses.replace(AuthSettings(), allowed_origins=own + origins) if origins else AuthSettings()
    settings = Settings(
        server=dataclasses.replace(ServerSettings(), port=port, state_dir=str(state), sim=True, viz3d=False),
        auth=auth,
    )
    config = uvicorn.Config(create_app(settings), host="127.0.0.1", port=port, log_level="warning")
    server = uvicorn.Server(config)
    thread = threading.Thread(target=lambda: asyncio.run(server.serve()), name="bench-video", daemon=True)
    thread.start()
    deadline = time.monotonic() + 60.0
    while not server.started:
        if time.monotonic() > deadline or not thread.is_alive():
            raise RuntimeError("the video bench server did not start")
        time.sleep(0.05)
    return f"http://127.0.0.1:{port}", server, thread


def _sizes_over(page: Any, seconds: float) -> dict[str, int]:
    """Wait ``seconds``, noting the picture size on the glass once a second (it adapts)."""
    sizes: dict[str, int] = {}
    for _ in range(max(1, round(seconds))):
        page.wait_for_timeout(1000)
        size = page.evaluate("window.amr.video.size")
        key = "x".join(map(str, size)) if size else "none"
        sizes[key] = sizes.get(key, 0) + 1
    return sizes


def _watch(
    browser: Any,
    base: str,
    seconds: float,
    init: str = "",
    sizes: dict[str, int] | None = None,
    rtp: list[dict[str, float] | None] | None = None,
    before_close: Any = None,
) -> tuple[list[dict[str, Any]], float]:
    ctx = browser.new_context(viewport={"width": 1400, "height": 900})
    if init:
        ctx.add_init_script(init)
    page = ctx.new_page()
    try:
        page.goto(f"{base}/login")
        page.fill("#username", USER[0])
        page.fill("#password", USER[1])
        page.click("#login-button")
        page.wait_for_url(f"{base}/")
        page.wait_for_function("window.amr && window.amr.video.firstFrameT !== null", timeout=60_000)
        first_ms = float(page.evaluate("window.amr.video.firstFrameT"))
        if rtp is not None:  # the receiver's counters are polled once a second
            page.wait_for_function("window.amr.video.rtp !== null", timeout=10_000)
        start = float(page.evaluate("performance.now()"))
        if rtp is not None:
            rtp.append(page.evaluate("window.amr.video.rtp"))
        seen = _sizes_over(page, seconds)
        if rtp is not None:
            rtp.append(page.evaluate("window.amr.video.rtp"))
        if before_close is not None:  # while the peer (and its track's figures) still exists
            before_close()
        if sizes is not None:
            sizes.update(seen)
        samples: list[dict[str, Any]] = page.evaluate(
            f"window.amr.video.samples.filter((s) => s.t >= {start})"
        )
        return samples, first_ms
    finally:
        ctx.close()


def _glass_to_glass(quick: bool) -> dict[str, Any]:
    try:
        from playwright.sync_api import sync_playwright
    except ImportError as exc:
        raise BenchError(
            "the video bench needs Playwright (pip install -e .[test]) and Debian's chromium"
        ) from exc
    seconds = 10.0 if quick else 30.0
    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="amr-bench-video-") as tmp:
        port = _free_port()
        proxy = _ProxyThread(("127.0.0.1", port))
        base, server, thread = _start_server(Path(tmp), port, (proxy.base,))
        try:
            with sync_playwright() as p:
                browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
                try:
                    _watch(browser, base, 2.0)  # warm up (numba, codecs) once
                    sizes: dict[str, int] = {}
                    rtp: list[dict[str, float] | None] = []
                    with EncoderTimer() as enc:

                        def take_breakdown() -> None:
                            out["video_webrtc_breakdown_ms"] = breakdown(server, enc, rtp)

                        samples, first_ms = _watch(
                            browser, base, seconds, sizes=sizes, rtp=rtp, before_close=take_breakdown
                        )
                    lat = [s["latency_ms"] for s in samples if s["lane"] == "webrtc"]
                    out["video_time_to_first_frame_ms"] = round(first_ms, 1)
                    out["video_webrtc_picture_sizes_s"] = sizes
                    out["video_webrtc_frames_shown_per_s"] = round(len(lat) / seconds, 1)
                    if lat:
                        out["video_webrtc_glass_to_glass_ms_p50"] = _pct(lat, 50)
                        out["video_webrtc_glass_to_glass_ms_p99"] = _pct(lat, 99)
                    out.update(_weak_link(browser, base, 15.0 if quick else 60.0))
                    slow = _weak_link(browser, base, 10.0 if quick else 30.0, 300e3, "video_slowlink")
                    out.update(slow)
                    sizes = {}
                    no_rtc = "delete window.RTCPeerConnection;"
                    samples, _ = _watch(browser, base, seconds, init=no_rtc, sizes=sizes)
                    lat = [s["latency_ms"] for s in samples if s["lane"] == "jpeg"]
                    out["video_jpeg_picture_sizes_s"] = sizes
                    out["video_jpeg_frames_shown_per_s"] = round(len(lat) / seconds, 1)
                    if lat:
                        out["video_jpeg_glass_to_glass_ms_p50"] = _pct(lat, 50)
                        out["video_jpeg_glass_to_glass_ms_p99"] = _pct(lat, 99)
                    out.update(_jpeg_weak_link(browser, proxy, 15.0 if quick else 60.0))
                finally:
                    browser.close()
        finally:
            proxy.close()
            server.should_exit = True
            thread.join(30.0)
    return out


class _ProxyThread:
    """The shaping TCP proxy on its own event loop thread, in front of ``target``."""

    def __init__(self, target: tuple[str, int]) -> None:
        from server.bench.weaklink import ShapingTcpProxy

        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=self.loop.run_forever, name="tcp-weak-link", daemon=True)
        self.thread.start()
        self.proxy = ShapingTcpProxy(target)
        port = asyncio.run_coroutine_threadsafe(self.proxy.start(), self.loop).result(10)
        self.base = f"http://127.0.0.1:{port}"

    def close(self) -> None:
        with contextlib.suppress(Exception):
            asyncio.run_coroutine_threadsafe(self.proxy.close(), self.loop).result(10)
        self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join(5.0)


def _jpeg_weak_link(browser: Any, proxy: _ProxyThread, seconds: float) -> dict[str, Any]:
    """The console through the shaping proxy, WebRTC unavailable: the JPEG lane."""
    ctx = browser.new_context(viewport={"width": 1400, "height": 900})
    ctx.add_init_script("delete window.RTCPeerConnection;")
    page = ctx.new_page()
    base = proxy.base
    try:
        page.goto(f"{base}/login", timeout=60_000)
        page.fill("#username", USER[0])
        page.fill("#password", USER[1])
        page.click("#login-button")
        page.wait_for_url(f"{base}/", timeout=60_000)
        page.wait_for_function("window.amr && window.amr.video.firstFrameT !== null", timeout=60_000)
        first_ms = float(page.evaluate("window.amr.video.firstFrameT"))
        start = float(page.evaluate("performance.now()"))
        sizes = _sizes_over(page, seconds)
        js = f"window.amr.video.samples.filter((s) => s.t >= {start})"
        samples: list[dict[str, Any]] = page.evaluate(js)
        lane = str(page.evaluate("window.amr.video.lane"))
    finally:
        ctx.close()
    lat = [s["latency_ms"] for s in samples if s["lane"] == "jpeg"]
    out: dict[str, Any] = {
        "video_weak_tcp_jpeg_lane": lane,
        "video_weak_tcp_jpeg_seconds": seconds,
        "video_weak_tcp_jpeg_time_to_first_frame_ms": round(first_ms, 1),
        "video_weak_tcp_jpeg_frames_shown_per_s": round(len(lat) / seconds, 2),
        "video_weak_tcp_jpeg_picture_sizes_s": sizes,
    }
    if lat:
        third = max(1, len(lat) // 3)
        out["video_weak_tcp_jpeg_glass_to_glass_ms_p50"] = _pct(lat, 50)
        out["video_weak_tcp_jpeg_glass_to_glass_ms_p99"] = _pct(lat, 99)
        out["video_weak_tcp_jpeg_first_third_ms_p50"] = _pct(lat[:third], 50)
        out["video_weak_tcp_jpeg_last_third_ms_p50"] = _pct(lat[-third:], 50)
        out["video_weak_tcp_jpeg_last_third_ms_p99"] = _pct(lat[-third:], 99)
    downs = [d for _, d in proxy.proxy.directions]
    out["video_weak_tcp_jpeg_proxy"] = {
        "connections": len(downs),
        "bytes_down": sum(d.bytes for d in downs),
        "stalled_segments_down": sum(d.stalls for d in downs),
        "segments_down": sum(d.segments for d in downs),
        "server_held_back_s": round(sum(d.backpressure_s for d in downs), 1),
    }
    return out


#: Routes the answer's media through the relay: ``window.__relay(sdp)`` is the benchmark's.
_RELAY_INIT = """
const orig = RTCPeerConnection.prototype.setRemoteDescription;
RTCPeerConnection.prototype.setRemoteDescription = async function (desc) {
  const sdp = await window.__relay(desc.sdp);
  return orig.call(this, { type: desc.type, sdp });
};
"""


def _weak_link(
    browser: Any, base: str, seconds: float, rate_bps: float = 1e6, prefix: str = "video_weaklink"
) -> dict[str, Any]:
    from server.bench.weaklink import ImpairedRelay, server_candidate, through_relay

    loop = asyncio.new_event_loop()
    thread = threading.Thread(target=loop.run_forever, name="weak-link", daemon=True)
    thread.start()
    relays: list[ImpairedRelay] = []

    def relay_for(sdp: str) -> str:
        starting = ImpairedRelay.start(server_candidate(sdp), rate_bps=rate_bps)
        fut = asyncio.run_coroutine_threadsafe(starting, loop)
        relay, port = fut.result(10)
        relays.append(relay)
        return through_relay(sdp, port)

    ctx = browser.new_context(viewport={"width": 1400, "height": 900})
    ctx.expose_function("__relay", relay_for)
    ctx.add_init_script(_RELAY_INIT)
    page = ctx.new_page()
    try:
        page.goto(f"{base}/login")
        page.fill("#username", USER[0])
        page.fill("#password", USER[1])
        page.click("#login-button")
        page.wait_for_url(f"{base}/")
        page.wait_for_function("window.amr && window.amr.video.firstFrameT !== null", timeout=60_000)
        start = float(page.evaluate("performance.now()"))
        sizes = _sizes_over(page, seconds)
        js = f"window.amr.video.samples.filter((s) => s.t >= {start})"
        samples: list[dict[str, Any]] = page.evaluate(js)
        lane = str(page.evaluate("window.amr.video.lane"))
    finally:
        ctx.close()
        for r in relays:
            loop.call_soon_threadsafe(r.close)
        loop.call_soon_threadsafe(loop.stop)
        thread.join(5.0)
    lat = [s["latency_ms"] for s in samples if s["lane"] == "webrtc"]
    out: dict[str, Any] = {
        f"{prefix}_lane": lane,
        f"{prefix}_seconds": seconds,
        f"{prefix}_picture_sizes_s": sizes,
    }
    out[f"{prefix}_frames_shown_per_s"] = round(len(lat) / seconds, 1)
    if lat:
        third = max(1, len(lat) // 3)
        out[f"{prefix}_glass_to_glass_ms_p50"] = _pct(lat, 50)
        out[f"{prefix}_glass_to_glass_ms_p99"] = _pct(lat, 99)
        out[f"{prefix}_first_third_ms_p50"] = _pct(lat[:third], 50)
        out[f"{prefix}_last_third_ms_p50"] = _pct(lat[-third:], 50)
    if relays:
        r = relays[-1]
        out[f"{prefix}_relay_dropped"] = {
            "loss_down": r.down.dropped_loss,
            "queue_down": r.down.dropped_queue,
            "sent_down": r.down.sent,
            "loss_up": r.up.dropped_loss,
        }
    return out


def run(quick: bool) -> dict[str, Any]:
    import os

    from server.bench.inputs import with_inputs

    results = {**_encode_cpu(quick), **_glass_to_glass(quick)}
    results["video_bench_load_avg_1min"] = round(os.getloadavg()[0], 2)  # the machine is shared
    seconds, weak = (10, 15) if quick else (30, 60)
    server = "create_app on the sim (switched camera device, rawvideo over loopback TCP, PyAV)"
    browser = f"headless {CHROMIUM} --disable-gpu on loopback"
    return with_inputs(
        "video",
        results,
        {
            "video_vp8_*": f"{45 if quick else 300} rendered 640x480 sim frames of a moving robot "
            "(corridor-office world, camera 1), aiortc Vp8Encoder at its default bitrate, thread CPU",
            "video_render_ms_p50": "sim.camera.CameraRenderer on the corridor-office world, camera 1",
            "video_time_to_first_frame_ms": f"{server}; {browser}; navigation start to the first frame",
            "video_webrtc_*": f"{server}; {browser}; WebRTC VP8, {seconds} s after a 2 s warm-up page",
            "video_jpeg_*": f"{server}; {browser} without RTCPeerConnection: the JPEG lane, {seconds} s",
            "video_weaklink_*": f"{server}; {browser}; WebRTC media through server.bench.weaklink "
            f"(1 Mbit/s, 100 ms one way, 2 % loss each way, 64 kB queue), {weak} s",
            "video_slowlink_*": f"{server}; {browser}; WebRTC media through server.bench.weaklink at "
            f"300 kbit/s (100 ms one way, 2 % loss each way, 64 kB queue), {10 if quick else 30} s: "
            "below the 640x480 rung's 450 kbit/s, so REMB must bring the picture down",
            "video_weak_tcp_jpeg_*": f"{server}; {browser} without RTCPeerConnection, the whole console "
            "(HTTP + websocket) through server.bench.weaklink.ShapingTcpProxy (1 Mbit/s, 100 ms one way, "
            f"2 % of 1448-byte segments stalled one round trip, 64 kB queue): the JPEG lane, {weak} s",
            "video_bench_load_avg_1min": "os.getloadavg() after the runs",
        },
    )
