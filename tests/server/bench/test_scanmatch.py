"""``server/bench/scanmatch.py``: per-scan timing of the scanmatch source on a named log;
the Freiburg figures need their logs (missing ones are an error, not a skipped figure)."""

from __future__ import annotations

from pathlib import Path

import pytest

from server.bench import scanmatch as bench
from server.errors import BenchError
from tests.util import FIXTURES

EXP2_HEAD = FIXTURES / "exp2_head.dat"


def test_quick_run_times_every_scan_of_the_given_log() -> None:
    result = bench.run(quick=True, log=EXP2_HEAD)
    key = "scanmatch_ms_per_scan_682_at_0.05"
    assert result["scanmatch_urg_scans"] == 60
    assert 0 < result[key] <= result[f"{key}_p95"] <= result[f"{key}_max"]
    assert result["scanmatch_inputs"] == {
        f"{key}*": f"{EXP2_HEAD}, 60 scans (the first only seeds the map), wheel odometry prior",
        "scanmatch_urg_scans": f"{EXP2_HEAD}, 60 scans",
    }


def test_run_source_stops_at_max_scans_and_keeps_one_pose_per_scan() -> None:
    ticks = iter(range(10_000))
    run = bench.run_source(EXP2_HEAD, max_scans=12, clock=lambda: float(next(ticks)))
    assert len(run.live) == len(run.scan_times_s) == 12
    assert all(t == 1.0 for t in run.scan_times_s)  # one tick of the injected clock per scan
    assert [s for s, _ in run.optimized] == [s for s, _ in run.live]
    assert run.wall_s > 0


def test_full_run_without_the_freiburg_logs_fails_before_measuring(tmp_path: Path) -> None:
    (tmp_path / "breezyslam-mines").mkdir()
    (tmp_path / "breezyslam-mines" / "exp2.dat").write_bytes(EXP2_HEAD.read_bytes())
    with pytest.raises(BenchError, match=r"freiburg-slam-benchmark/intel.sort.bag not found"):
        bench.run(quick=False, data_dir=tmp_path)


def test_quick_run_without_exp2_is_an_error(tmp_path: Path) -> None:
    with pytest.raises(BenchError, match=r"breezyslam-mines/exp2.dat not found"):
        bench.run(quick=True, data_dir=tmp_path)
