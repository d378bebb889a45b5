"""The video bench's encoder figures are real measurements in the merged-dict shape."""

from __future__ import annotations

import pytest

from server.bench import video as bench


def test_encode_figures_are_measured() -> None:
    result = bench._encode_cpu(quick=True)
    assert set(result) == {
        "video_vp8_encode_ms_per_frame",
        "video_vp8_encode_cpu_share_of_core",
        "video_vp8_bitrate_kbps_at_15fps",
        "video_render_ms_p50",
    }
    assert result["video_vp8_encode_ms_per_frame"] > 0 and result["video_render_ms_p50"] > 0
    # The share of a core is the per-frame CPU at 15 frames per second.
    share = result["video_vp8_encode_ms_per_frame"] * 15 / 1000
    assert abs(result["video_vp8_encode_cpu_share_of_core"] - share) < 0.01
    assert 50 < result["video_vp8_bitrate_kbps_at_15fps"] < 5000  # a real VP8 stream, not empty


def test_every_figure_names_its_inputs(monkeypatch: pytest.MonkeyPatch) -> None:
    browser_figures = {
        "video_time_to_first_frame_ms": 1.0,
        "video_webrtc_glass_to_glass_ms_p50": 1.0,
        "video_jpeg_glass_to_glass_ms_p50": 1.0,
        "video_weaklink_glass_to_glass_ms_p50": 1.0,
        "video_weak_tcp_jpeg_glass_to_glass_ms_p50": 1.0,
        "video_slowlink_glass_to_glass_ms_p50": 1.0,
    }
    monkeypatch.setattr(bench, "_glass_to_glass", lambda quick: browser_figures)  # no Chromium here
    result = bench.run(quick=True)
    inputs = result.pop("video_inputs")
    assert set(inputs) == {
        "video_vp8_*",
        "video_render_ms_p50",
        "video_time_to_first_frame_ms",
        "video_webrtc_*",
        "video_jpeg_*",
        "video_weaklink_*",
        "video_weak_tcp_jpeg_*",
        "video_slowlink_*",
        "video_bench_load_avg_1min",
    }
    assert result["video_bench_load_avg_1min"] >= 0
