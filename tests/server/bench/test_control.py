"""``server/bench/control.py``: every load is named in the figures and described in the inputs."""

from __future__ import annotations

from server.bench import control as bench
from server.bench.control_clients import LOADS, ProbeResult
from server.bench.inputs import with_inputs


def test_every_figure_is_described_by_one_input_pattern() -> None:
    figures = {
        "control_estop_to_register_ms": {name: {} for name in LOADS},
        "control_estop_to_state_ms": {name: {} for name in LOADS},
        "control_pose_gap_ms": {name: {} for name in LOADS},
        "control_unauth_body_rss_growth_mib": 0.0,
    }
    inputs = {
        "control_estop_*": "x",
        "control_pose_gap_ms": "y",
        "control_unauth_body_rss_growth_mib": "z",
    }
    assert with_inputs("control", figures, inputs)["control_inputs"] == inputs
    assert set(LOADS) == {
        "idle",
        "heavy_revision",
        "big_map_download",
        "login_loop",
        "viewer_flood",
        "unauth_body",
    }
    assert LOADS["idle"] is None and all(v is not None for k, v in LOADS.items() if k != "idle")


def test_rss_is_read_from_proc() -> None:
    assert 1.0 < bench._rss_mib() < 1e6


def test_gil_lateness_covers_each_interval_and_load_and_restores_the_interval() -> None:
    import sys

    before = sys.getswitchinterval()
    figures = bench._gil_lateness(0.1)
    assert sys.getswitchinterval() == before
    assert set(figures) == {"5ms", "1ms"}
    for row in figures.values():
        assert set(row) == {"none", "python", "json_dumps"}
        assert all(r["n"] >= 1 and r["max"] >= r["p50"] for r in row.values())


def test_match_pairs_each_press_with_its_own_reception_and_skips_unseen_ones() -> None:
    ms = 1_000_000
    probe = ProbeResult(
        sent_ns=[0, 100 * ms, 200 * ms],
        state_ns=[5 * ms, 0, 212 * ms],  # the second press's SafetyState never came
        register_ns=[4 * ms, 103 * ms, 0],  # the third press never reached the register
        pose_ns=[0, 50 * ms, 150 * ms],
    )
    received = [1 * ms, 2 * ms, 101 * ms, 250 * ms]  # a stray second reception, and a late one
    run = bench._match(probe, received)
    assert run.to_register == [4.0, 3.0]
    assert run.received_to_register == [3.0, 2.0]  # the first reception after each send
    assert run.to_state == [5.0, 12.0]
    assert run.pose_gap == [50.0, 100.0]
