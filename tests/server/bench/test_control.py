"""``server/bench/control.py``: every load is named in the figures and described in the inputs."""

from __future__ import annotations

from server.bench import control as bench
from server.bench.inputs import with_inputs


def test_every_figure_is_described_by_one_input_pattern() -> None:
    figures = {
        "control_estop_to_register_ms": {name: {} for name in bench.LOADS},
        "control_estop_to_state_ms": {name: {} for name in bench.LOADS},
        "control_pose_gap_ms": {name: {} for name in bench.LOADS},
        "control_unauth_body_rss_growth_mib": 0.0,
    }
    inputs = {
        "control_estop_*": "x",
        "control_pose_gap_ms": "y",
        "control_unauth_body_rss_growth_mib": "z",
    }
    assert with_inputs("control", figures, inputs)["control_inputs"] == inputs
    assert set(bench.LOADS) == {
        "idle",
        "heavy_revision",
        "big_map_download",
        "login_loop",
        "viewer_flood",
        "unauth_body",
    }
    assert bench.LOADS["idle"] is None and all(v is not None for k, v in bench.LOADS.items() if k != "idle")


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
