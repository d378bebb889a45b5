"""``server/bench/submaps.py``: figures in the shape ``amr-console bench`` merges, naming
their inputs."""

from __future__ import annotations

from server.bench import submaps as bench
from tests.util import FIXTURES


def test_quick_run_reports_rates_and_a_recomposition_that_changed_tiles() -> None:
    result = bench.run(quick=True, log=FIXTURES / "exp2_head.dat")
    for key in ("submap_integrate_scans_per_s", "live_plus_submap_scans_per_s"):
        assert set(result[key]) == {"480x360@0.2", "1920x1440@0.05"}
        assert all(isinstance(v, int) and v > 0 for v in result[key].values())
    for key in ("recompose_all_moved", "recompose_last_tenth_moved"):
        fig = result[key]
        assert fig["tiles"] > 0 and fig["delta_bytes"] > 0 and fig["total_ms"] > 0
    # Moving a tenth of the submaps changes fewer tiles than moving all of them.
    assert result["recompose_last_tenth_moved"]["tiles"] < result["recompose_all_moved"]["tiles"]
    assert result["recompose_submaps"] == bench.COPIES**2  # 60 scans: one submap per copy
    assert "exp2_head.dat, 60 scans" in result["submaps_inputs"]["*_scans_*"]
