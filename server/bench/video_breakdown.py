"""The WebRTC glass-to-glass breakdown of the video benchmark (``server.bench.video``): where
the time goes on the server (capture to the track, to the encoder's input, the VP8 encode,
encoder restarts) and in Chromium (its ``inbound-rtp`` counters: jitter buffer, decoding,
key frames)."""

from __future__ import annotations

import time
from typing import Any

import numpy as np


def _pct(values: list[float], q: float) -> float:
    return round(float(np.percentile(np.asarray(values), q)), 1)


class EncoderTimer:
    """Times aiortc's VP8 ``encode`` calls (wall clock on the encoder's worker thread, so
    waits for the GIL and the cores count) and counts encoder restarts (each one a key frame)
    while the block runs: the benchmark's breakdown of the server side."""

    def __enter__(self) -> EncoderTimer:
        from aiortc.codecs import vpx

        self.encode_ms: list[float] = []
        self.restarts = 0
        self._vpx = vpx
        self._orig = orig = vpx.Vp8Encoder.encode
        timer = self

        def timed(enc: Any, frame: Any, force_keyframe: bool = False) -> Any:
            before = enc.codec
            t0 = time.perf_counter()
            result = orig(enc, frame, force_keyframe)
            timer.encode_ms.append((time.perf_counter() - t0) * 1e3)
            if enc.codec is not before:
                timer.restarts += 1
            return result

        vpx.Vp8Encoder.encode = timed  # type: ignore[method-assign,assignment]
        return self

    def __exit__(self, *exc: object) -> None:
        self._vpx.Vp8Encoder.encode = self._orig  # type: ignore[method-assign]


def breakdown(server: Any, enc: EncoderTimer, rtp: list[dict[str, float] | None]) -> dict[str, Any]:
    """Where the glass-to-glass time goes: on the server, capture (the frame's arrival from
    the capture thread) to the track taking it from the slot, and to the encoder's input
    (after scaling and conversion), and the encoding; in Chromium (``inbound-rtp``
    over the window), the jitter buffer, the decoding, and receive-to-decoded in all."""
    from server.app_state import get_state

    out: dict[str, Any] = {}
    runtime = get_state(server.config.app).runtime
    video = getattr(runtime, "video", None)
    tracks = list(video.peers.tracks.values()) if video else []
    taken = [ms for t in tracks for ms in t.taken_ms]
    if taken:
        out["server_capture_to_track_p50"] = _pct(taken, 50)
        out["server_capture_to_track_p99"] = _pct(taken, 99)
    handoff = [ms for t in tracks for ms in t.handoff_ms]
    if handoff:
        out["server_capture_to_encoder_p50"] = _pct(handoff, 50)
        out["server_capture_to_encoder_p99"] = _pct(handoff, 99)
    if enc.encode_ms:
        out["server_vp8_encode_p50"] = _pct(enc.encode_ms, 50)
        out["server_vp8_encode_p99"] = _pct(enc.encode_ms, 99)
    out["server_encoder_restarts"] = enc.restarts
    a, b = (rtp[0], rtp[1]) if len(rtp) == 2 else (None, None)
    if a is not None and b is not None:
        emitted = b["jitterBufferEmittedCount"] - a["jitterBufferEmittedCount"]
        decoded = b["framesDecoded"] - a["framesDecoded"]
        if emitted > 0:
            jitter = b["jitterBufferDelay"] - a["jitterBufferDelay"]
            out["browser_jitter_buffer_avg"] = round(jitter / emitted * 1e3, 1)
        if decoded > 0:
            decode = b["totalDecodeTime"] - a["totalDecodeTime"]
            out["browser_decode_avg"] = round(decode / decoded * 1e3, 1)
            delay = b["totalProcessingDelay"] - a["totalProcessingDelay"]
            out["browser_receive_to_decoded_avg"] = round(delay / decoded * 1e3, 1)
        out["browser_key_frames"] = b["keyFramesDecoded"] - a["keyFramesDecoded"]
        out["browser_frames_dropped"] = b["framesDropped"] - a["framesDropped"]
    return out
