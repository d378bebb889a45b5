"""``server/bench/mapping.py``: real figures in the shape ``amr-console bench`` merges, each
naming its input; no silent fallback when the real log is missing."""

from __future__ import annotations

from pathlib import Path

import pytest

from server.bench import mapping as bench
from server.errors import BenchError
from tests.util import FIXTURES

EXP2_HEAD = FIXTURES / "exp2_head.dat"


def test_quick_run_reports_positive_medians_for_both_grids_and_names_the_log() -> None:
    result = bench.run(quick=True, log=EXP2_HEAD)
    per_s = ("integrate_scans_per_s", "worst_case_scans_per_s")
    per_cpu_s = ("integrate_scans_per_cpu_s", "worst_case_scans_per_cpu_s")
    assert set(result) == {*per_s, *per_cpu_s, "mapping_bench_load_avg_1min", "mapping_inputs"}
    assert result["mapping_bench_load_avg_1min"] >= 0
    for key in per_s + per_cpu_s:
        assert set(result[key]) == {"480x360@0.2", "1920x1440@0.05"}
        assert all(isinstance(v, int) and v > 0 for v in result[key].values())
    inputs = result["mapping_inputs"]
    assert f"{EXP2_HEAD}, 60 scans" in inputs["integrate_scans_*"]
    assert "682 hits at 5.6 m" in inputs["worst_case_scans_*"]


def test_missing_shared_log_is_an_error_naming_the_file_and_the_folder(tmp_path: Path) -> None:
    with pytest.raises(BenchError, match=r"breezyslam-mines/exp2.dat not found in .*AMR_SHARED_DATA") as info:
        bench.run(quick=True, data_dir=tmp_path)
    assert str(tmp_path) in str(info.value)


def test_the_log_in_the_data_folder_is_named_relative_to_it(tmp_path: Path) -> None:
    (tmp_path / "breezyslam-mines").mkdir()
    (tmp_path / "breezyslam-mines" / "exp2.dat").write_bytes(EXP2_HEAD.read_bytes())
    assert bench.exp2_path(tmp_path) == tmp_path / "breezyslam-mines" / "exp2.dat"
    _, beams = bench.load_exp2(bench.exp2_path(tmp_path))
    assert len(beams) == 60


def test_exp2_fixture_poses_and_beams() -> None:
    poses, beams = bench.load_exp2(EXP2_HEAD)
    assert len(poses) == len(beams) == 60
    assert all(b.angles_rad.shape[0] <= 682 for b in beams)
    # The robot starts at the origin, laser 0.145 m ahead, and drives forward.
    assert (poses[0].x_m, poses[0].y_m) == (0.145, 0.0)
    assert poses[-1].x_m > poses[0].x_m


def test_an_empty_log_is_refused(tmp_path: Path) -> None:
    empty = tmp_path / "empty.dat"
    empty.write_text("")
    with pytest.raises(ValueError, match="no scans"):
        bench.load_exp2(empty)
