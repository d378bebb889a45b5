"""The video bench's encoder figures are real measurements in the merged-dict shape."""

from __future__ import annotations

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
