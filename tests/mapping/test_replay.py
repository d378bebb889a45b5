"""``amr-console replay`` end to end through the real CLI, and its failure modes."""

from __future__ import annotations

import itertools
import json
import math
import tracemalloc
import types
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mapping import mapfiles
from mapping.logs import ScanEvent, open_log
from mapping.logs.events import seconds_text_to_ns
from mapping.replay import replay_log
from mapping.trajectory import read_tum
from mapping.types import Pose2D
from server.cli.main import main
from tests.mapping.test_logs import CLF, write_bag
from tests.util import FIXTURES

EXP2_HEAD = FIXTURES / "exp2_head.dat"


def leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


def test_replay_exp2_head_writes_maps_and_a_trajectory(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    assert main(["replay", str(EXP2_HEAD), "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert sorted(p.name for p in out.iterdir()) == ["map.pgm", "map.png", "map.yaml", "trajectory.tum"]
    assert leftovers(tmp_path) == ["run"]  # no temporary folder left
    assert "scans:           60" in captured.out
    assert "distance driven:" in captured.out and "scans/s" in captured.out
    assert "60/60" in captured.err  # the progress bar went to stderr
    # One pose per scan, stamped with that scan's own time, in full precision.
    stamps = [e.stamp_ns for e in open_log(EXP2_HEAD).events() if isinstance(e, ScanEvent)]
    lines = (out / "trajectory.tum").read_text().splitlines()
    assert [seconds_text_to_ns(line.split()[0]) for line in lines] == stamps
    trajectory = read_tum(out / "trajectory.tum")
    assert len(trajectory) == 60
    travelled = sum(
        math.hypot(b.x_m - a.x_m, b.y_m - a.y_m) for (_, a), (_, b) in itertools.pairwise(trajectory)
    )
    reported = float(captured.out.split("distance driven:")[1].split()[0])
    assert reported == pytest.approx(travelled, abs=0.01) and reported > 0.5
    # The map files load back, with the Mines preset's 0.05 m cells and walls in them.
    grid = mapfiles.load_map_yaml(out / "map.yaml")
    assert grid.resolution_m == pytest.approx(0.05)
    occ = grid.occupancy()
    assert (occ > 65).sum() > 50 and ((occ >= 0) & (occ < 20)).sum() > 1000
    # The PNG holds the same trinary pixels as the PGM.
    from PIL import Image

    pgm = Image.open(out / "map.pgm")
    png = Image.open(out / "map.png")
    assert pgm.size == png.size == (grid.width, grid.height)
    assert pgm.tobytes() == png.tobytes()


def test_config_file_and_pose_flag_override_the_preset(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = tmp_path / "robot.toml"
    cfg.write_text("[grid]\nresolution_m = 0.1\nwidth_cells = 300\nheight_cells = 300\n")
    out = tmp_path / "run"
    args = ["replay", str(EXP2_HEAD), "--out", str(out), "--config", str(cfg), "--pose", "fused", "--json"]
    assert main(args) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["pose_source"] == "fused" and summary["log_format"] == "breezyslam"
    assert summary["scans"] == 60 and summary["map_size_m"] == [30.0, 30.0]
    assert mapfiles.load_map_yaml(out / "map.yaml").resolution_m == pytest.approx(0.1)


def test_truncated_log_fails_cleanly_with_no_output(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = tmp_path / "cut.dat"
    log.write_bytes(EXP2_HEAD.read_bytes()[:-700])
    out = tmp_path / "run"
    assert main(["replay", str(log), "--out", str(out), "--no-progress"]) == 1
    err = capsys.readouterr().err
    assert "cut.dat:60: expected 707 tokens" in err
    assert not out.exists()
    assert leftovers(tmp_path) == ["cut.dat"]


@pytest.mark.parametrize(
    ("name", "content", "message"),
    [
        ("garbage.dat", b"\x00\xff" * 100, "unrecognised log format"),
        ("broken.bag", b"#ROSBAG V2.0\n" + b"\x07" * 500, "cannot read ROS bag"),
        ("empty.clf", b"", "empty"),
    ],
)
def test_bad_logs_give_a_clear_error_and_no_output(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], name: str, content: bytes, message: str
) -> None:
    log = tmp_path / name
    log.write_bytes(content)
    out = tmp_path / "run"
    assert main(["replay", str(log), "--out", str(out), "--no-progress"]) == 1
    assert message in capsys.readouterr().err
    assert leftovers(tmp_path) == [name]


def test_bad_config_names_the_key(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "robot.toml"
    cfg.write_text("[kinematics]\nwheel_radius_m = -1\n")
    out = tmp_path / "run"
    assert main(["replay", str(EXP2_HEAD), "--out", str(out), "--config", str(cfg)]) == 1
    assert "kinematics.wheel_radius_m: expected a positive number, got -1" in capsys.readouterr().err
    assert not out.exists()


def test_existing_output_is_kept_unless_forced(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    assert main(["replay", str(EXP2_HEAD), "--out", str(out), "--no-progress"]) == 1
    assert "not empty" in capsys.readouterr().err
    assert leftovers(out) == ["keep.txt"]
    assert main(["replay", str(EXP2_HEAD), "--out", str(out), "--no-progress", "--force"]) == 0
    assert leftovers(out) == ["map.pgm", "map.png", "map.yaml", "trajectory.tum"]
    assert leftovers(tmp_path) == ["run"]


def test_replay_of_odometry_pose_logs_uses_interpolated_odometry(tmp_path: Path) -> None:
    clf = tmp_path / "tiny.clf"
    clf.write_text(CLF)
    summary = replay_log(clf, tmp_path / "clf")
    assert summary.log_format == "carmen" and summary.scans == 2
    traj = read_tum(tmp_path / "clf" / "trajectory.tum")
    # The first odometry pose is the origin; the FLASER at 100.5 s carries pose (1, 2, 0.5).
    assert traj[0][0] == 100_500_001_000
    assert (traj[0][1].x_m, traj[0][1].y_m, traj[0][1].theta_rad) == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
    # The ROBOTLASER1 at 101 s: odometry (1.6, 2.6, 0.8) relative to (1, 2, 0.5).
    rel_x = math.cos(-0.5) * 0.6 - math.sin(-0.5) * 0.6
    rel_y = math.sin(-0.5) * 0.6 + math.cos(-0.5) * 0.6
    assert (traj[1][1].x_m, traj[1][1].y_m, traj[1][1].theta_rad) == pytest.approx((rel_x, rel_y, 0.3))
    bag = tmp_path / "tiny.bag"
    write_bag(bag)
    summary = replay_log(bag, tmp_path / "bag")
    assert summary.log_format == "rosbag" and summary.scans == 4
    poses = [p for _, p in read_tum(tmp_path / "bag" / "trajectory.tum")]
    # Odometry i at t = 1000 + i s is (i, -i, 0.1 i); scans come 1 us later.
    assert poses[3].theta_rad == pytest.approx(0.3, abs=1e-6)
    assert math.hypot(poses[3].x_m, poses[3].y_m) == pytest.approx(math.hypot(3, 3), abs=1e-5)


def _repeated_log(path: Path, copies: int) -> None:
    lines = EXP2_HEAD.read_text().splitlines()
    span_us = int(lines[-1].split()[0]) - int(lines[0].split()[0]) + 100_000
    with path.open("w") as f:
        for c in range(copies):
            for line in lines:
                tokens = line.split(" ")
                tokens[0] = str(int(tokens[0]) + c * span_us)
                f.write(" ".join(tokens) + "\n")


def test_replay_memory_stays_flat_as_the_log_grows(tmp_path: Path) -> None:
    peaks = []
    replay_log(EXP2_HEAD, tmp_path / "warm-up")  # imports and caches, outside the trace
    for copies in (2, 6):
        log = tmp_path / f"x{copies}.dat"
        _repeated_log(log, copies)
        tracemalloc.start()
        replay_log(log, tmp_path / f"again{copies}")
        peaks.append(tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
    # Three times the scans, the same peak: the grid and one scan at a time. Keeping even
    # 150 bytes per scan (a trajectory list) would add 36 kB here.
    assert peaks[1] <= peaks[0] + 16 * 1024


def test_a_scan_the_grid_rejects_is_a_located_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # Odometry that jumps by 2e308 m overflows to an infinite pose, which the grid refuses.
    clf = tmp_path / "absurd.clf"
    clf.write_text("ODOM 1e308 0 0 0 0 0 1.0 h 1.0\nFLASER 3 1.0 1.0 1.0 0 0 0 -1e308 0 0 2.0 h 2.0\n")
    out = tmp_path / "run"
    assert main(["replay", str(clf), "--out", str(out), "--no-progress"]) == 1
    err = capsys.readouterr().err
    assert "absurd.clf: scan at t = 2.000000000 s:" in err and "finite" in err
    assert leftovers(tmp_path) == ["absurd.clf"]


@pytest.mark.data
def test_fr079_odometry_replay_agrees_with_the_short_relations(
    shared_data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from mapping.evaluate import evaluate_relations, read_relations

    folder = shared_data / "freiburg-slam-benchmark"
    out = tmp_path / "fr079"
    assert main(["replay", str(folder / "fr079.sort.bag"), "--out", str(out), "--pose", "odometry"]) == 0
    assert "scans:           4934" in capsys.readouterr().out
    assert main(["evaluate", str(out / "trajectory.tum"), str(folder / "fr079.relations"), "--json"]) == 0
    metrics = json.loads(capsys.readouterr().out)
    assert metrics["matched"] == metrics["total"] == 1685
    # Odometry drifts over the long loop-closing relations, but over a second or two it is
    # good to centimetres: frames, interpolation and stamps line up.
    short = [r for r in read_relations(folder / "fr079.relations") if abs(r.t2_ns - r.t1_ns) < 5_000_000_000]
    local = evaluate_relations(read_tum(out / "trajectory.tum"), short)
    assert local.matched == len(short) > 500
    assert local.trans_abs_mean_m < 0.1 and local.rot_abs_mean_deg < 4.0
    assert metrics["trans_abs_mean_m"] > local.trans_abs_mean_m


def test_replay_continues_on_a_given_map(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    lines = EXP2_HEAD.read_text().splitlines(keepends=True)
    first, second = tmp_path / "first.dat", tmp_path / "second.dat"
    first.write_text("".join(lines[:30]))
    second.write_text("".join(lines[30:]))
    assert main(["replay", str(first), "--out", str(tmp_path / "a"), "--no-progress"]) == 0
    before = mapfiles.load_map_yaml(tmp_path / "a" / "map.yaml").occupancy()
    args = ["replay", str(second), "--out", str(tmp_path / "b"), "--no-progress"]
    assert main([*args, "--map", str(tmp_path / "a" / "map.yaml")]) == 0
    after = mapfiles.load_map_yaml(tmp_path / "b" / "map.yaml").occupancy()
    assert main([*args[:3], str(tmp_path / "alone"), "--no-progress"]) == 0
    alone = mapfiles.load_map_yaml(tmp_path / "alone" / "map.yaml").occupancy()
    assert after.shape == before.shape
    # The second run adds to the first map: what was known stays known (but for cells
    # the new scans moved into the trinary "unknown" band), and the result knows more
    # than the second run alone.
    assert ((before >= 0) & (after >= 0)).sum() > 0.95 * (before >= 0).sum()
    assert (after >= 0).sum() > (alone >= 0).sum()
    free_before, free_after = (before >= 0) & (before < 20), (after >= 0) & (after < 20)
    assert free_before.sum() > 1000
    assert (free_after & free_before).sum() > 0.9 * free_before.sum()
    capsys.readouterr()
    assert main([*args, "--force", "--map", str(tmp_path / "missing.yaml")]) == 1
    assert "missing.yaml" in capsys.readouterr().err


class _ClosingGraph:
    """The real odometry source plus a one-node pose graph whose last scan "optimises" the
    node one metre east: the whole run moves by exactly 20 cells."""

    def __init__(self, inner: Any) -> None:
        from mapping.scanmatch.posegraph import PoseGraph

        self.inner = inner
        self.slam = types.SimpleNamespace(graph=PoseGraph(), loops_closed=0)
        self.scans = 0

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)

    def on_scan(self, beams: Any, grid: Any, mount: Any) -> Any:
        pose, cov = self.inner.on_scan(beams, grid, mount)
        graph = self.slam.graph
        if len(graph) == 0:
            graph.add_node(pose)
        self.scans += 1
        if self.scans == 60:
            p = graph.pose(0)
            graph.set_poses(np.array([[p.x_m + 1.0, p.y_m, p.theta_rad]]))
            self.slam.loops_closed = 1
            # As a real graph's: the pose of the closing scan is on the optimised graph.
            pose = Pose2D(pose.x_m + 1.0, pose.y_m, pose.theta_rad)
        return pose, cov


def test_replay_saves_the_map_composed_at_the_optimised_poses(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from mapping import replay as replay_module

    replay_module.replay_log(EXP2_HEAD, tmp_path / "plain")
    real = replay_module.make_pose_source
    monkeypatch.setattr(replay_module, "make_pose_source", lambda cfg, name: _ClosingGraph(real(cfg, name)))
    replay_module.replay_log(EXP2_HEAD, tmp_path / "closed")
    plain = mapfiles.load_map_yaml(tmp_path / "plain" / "map.yaml")
    closed = mapfiles.load_map_yaml(tmp_path / "closed" / "map.yaml")
    assert (plain.width, plain.height, plain.origin_x_m) == (closed.width, closed.height, closed.origin_x_m)
    a, b = plain.occupancy(), closed.occupancy()
    assert (a[:, :-20] >= 0).sum() > 1000
    # The saved map is the run moved with its node: 20 cells east, cell for cell (the last
    # scan, seen from the optimised pose, moves with it).
    assert np.array_equal(b[:, 20:], a[:, :-20])
    assert (b[:, :20] == -1).all()
