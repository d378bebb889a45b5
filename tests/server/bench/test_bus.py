"""``server/bench/bus.py``: compass decode rates per format and the PLC telemetry rate
against the real pymodbus emulator, each figure naming its input."""

from __future__ import annotations

from drivers.compass.types import COMPASS_FORMATS
from server.bench import bus as bench


def test_decode_rate_counts_decoded_frames() -> None:
    assert bench._decode_rate("hmr3000", frames=50) > 0


def test_quick_run_polls_the_plc_near_20_hz_and_names_its_inputs() -> None:
    result = bench.run(quick=True)
    assert set(result["compass_decode_frames_per_s"]) == set(COMPASS_FORMATS)
    assert all(v > 0 for v in result["compass_decode_frames_per_s"].values())
    # The driver polls at 20 Hz; on a loaded machine some polls run late, never early.
    assert 5.0 < result["plc_telemetry_hz"] <= 21.0
    assert result["plc_cpu_percent"] > 0
    inputs = result["bus_inputs"]
    assert inputs["plc_*"].endswith("polling at 20 Hz for 2 s")
    assert inputs["compass_decode_frames_per_s"].startswith(f"{bench.FRAMES} frames per format")
