"""The mapping bench section returns real figures in the shape ``amr-console bench`` merges."""

from __future__ import annotations

from pathlib import Path

from server.bench import mapping as bench


def test_quick_run_reports_positive_medians_for_both_grids(tmp_path: Path) -> None:
    # An empty data folder: the bench falls back to the committed head of exp2.dat.
    result = bench.run(quick=True, data_dir=tmp_path)
    per_s = ("integrate_scans_per_s", "worst_case_scans_per_s")
    per_cpu_s = ("integrate_scans_per_cpu_s", "worst_case_scans_per_cpu_s")
    assert set(result) == {*per_s, *per_cpu_s, "mapping_bench_load_avg_1min"}
    assert result["mapping_bench_load_avg_1min"] >= 0
    for key in per_s + per_cpu_s:
        assert set(result[key]) == {"480x360@0.2", "1920x1440@0.05"}
        assert all(isinstance(v, int) and v > 0 for v in result[key].values())


def test_exp2_fixture_poses_and_beams() -> None:
    poses, beams = bench.load_exp2(bench.FIXTURE)
    assert len(poses) == len(beams) == 60
    assert all(b.angles_rad.shape[0] <= 682 for b in beams)
    # The robot starts at the origin, laser 0.145 m ahead, and drives forward.
    assert (poses[0].x_m, poses[0].y_m) == (0.145, 0.0)
    assert poses[-1].x_m > poses[0].x_m
