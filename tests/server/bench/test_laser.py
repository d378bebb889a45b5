"""``server/bench/laser.py``: decode rates of real SCIP replies and the driver reading a real
emulator process over a pty, each figure naming its input."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.laser.codec import encode_scan
from server.bench import laser as bench


def test_decode_rates_are_positive_for_a_decodable_reply() -> None:
    values = np.random.default_rng(0).integers(20, 5600, 682).astype(np.uint32)
    reply = encode_scan(b"GD0044072500", "00", 123_456, values, 3)
    cpu, wall = bench._decode_rates(reply, batch=20, repeats=3)
    assert cpu > 0 and wall > 0


def test_a_reply_that_does_not_decode_is_refused() -> None:
    with pytest.raises(RuntimeError, match="does not decode"):
        bench._decode_rates(b"GD0044072500\n00P\n", batch=1, repeats=1)


def test_quick_run_counts_scans_from_the_emulator_without_errors() -> None:
    result = bench.run(quick=True)
    assert result["laser_decode_replies_per_s"] > 0 and result["laser_decode_md_replies_per_s"] > 0
    # About 3 s of MD at 10 Hz from the emulator subprocess, decoded without a bad checksum.
    assert result["laser_pty_scans"] >= 10
    assert result["laser_pty_checksum_errors"] == 0
    assert result["laser_pty_seconds"] >= 3.0
    inputs = result["laser_inputs"]
    assert set(inputs) == {"laser_decode_*", "laser_pty_*", "laser_bench_load_average_1min"}
    assert "emulate laser --pty" in inputs["laser_pty_*"] and "3 s" in inputs["laser_pty_*"]
