"""``server/bench/server.py``: streaming latency and bandwidth against a real uvicorn server
with real websocket viewers, and drive-to-register latency through the real PLC driver."""

from __future__ import annotations

from server.bench import server as bench


def test_percentiles_of_a_known_sample() -> None:
    assert bench._pct([float(v) for v in range(1, 101)]) == {"p50": 50.5, "p99": 99.01, "n": 100}


def test_short_run_measures_every_figure_and_names_its_inputs() -> None:
    result = bench.run(quick=True, seconds=1.0, cycles=4)
    for viewers, clients in (("1_viewer", 1), ("20_viewers", 20), ("20_viewers_recomposing", 20)):
        lat = result["server_scan_to_delta_ms"][viewers]
        assert lat["n"] >= clients and 0 < lat["p50"] <= lat["p99"]
    # The recomposing run did re-compose (the map moved under the viewers).
    assert result["server_recompositions"]["count"] >= 1
    stream = result["server_stream_bytes_per_s"]
    assert 0 < stream["map_frames"] <= stream["all_frames"]
    # Streaming tiles costs far less than sending the raw map on every scan.
    assert result["server_stream_ratio"]["map_vs_raw"] < 0.05
    for rate in ("plc_poll_20hz", "plc_poll_50hz"):
        # A cycle whose tracks did not move yet (the first one's re-arm) is not timed.
        drive = result["server_drive_to_register_ms"][rate]
        assert 1 <= drive["n"] <= 4 and 0 < drive["p50"] <= drive["p99"]
    inputs = result["server_inputs"]
    assert "10 Hz scans, 1 s with 1 and with 20 viewers" in inputs["server_scan_to_delta_ms"]
    assert "4 deadman-release cycles" in inputs["server_drive_to_register_ms"]
