"""The Kuemmerle relations metric and TUM I/O, on hand-made data with known answers."""

from __future__ import annotations

import io
import math
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mapping.evaluate import Relation, evaluate_by_length, evaluate_relations, read_relations
from mapping.logs import LogFormatError
from mapping.trajectory import read_tum, write_tum
from mapping.types import Pose2D

S = 1_000_000_000

TRAJECTORY = [
    (1 * S, Pose2D(0.0, 0.0, 0.0)),
    (2 * S, Pose2D(1.0, 0.0, 0.0)),
    (3 * S, Pose2D(1.0, 1.0, math.pi / 2)),
    (4 * S, Pose2D(1.0, 2.0, math.pi / 2)),
]


def relations_text() -> str:
    # 1->2 exact; 2->3 reference 0.1 m further ahead than estimated; 3->4 reference turned
    # by 10 deg with the same translation; the last one refers to a missing stamp.
    return "\n".join(
        [
            "# t1 t2 x y z roll pitch yaw",
            "1.000000 2.000000 1.0 0.0 0.0 0.0 0.0 0.0",
            f"2.000000 3.000000 0.1 1.0 0.0 0.0 0.0 {math.pi / 2!r}",
            f"3.000000 4.000000 1.0 0.0 0.0 0.0 0.0 {math.radians(10)!r}",
            "4.000000 9.000000 1.0 0.0 0.0 0.0 0.0 0.0",
        ]
    )


def test_known_answer(tmp_path: Path) -> None:
    rel = tmp_path / "r.relations"
    rel.write_text(relations_text() + "\n")
    m = evaluate_relations(TRAJECTORY, read_relations(rel))
    assert (m.matched, m.total) == (3, 4)
    trans = [0.0, 0.1, 0.0]
    rot = [0.0, 0.0, 10.0]

    def mean(v: list[float]) -> float:
        return sum(v) / len(v)

    def std(v: list[float]) -> float:
        mu = mean(v)
        return math.sqrt(sum((x - mu) ** 2 for x in v) / len(v))

    assert m.trans_abs_mean_m == pytest.approx(mean(trans))
    assert m.trans_abs_std_m == pytest.approx(std(trans))
    assert m.trans_sq_mean_m2 == pytest.approx(mean([t * t for t in trans]))
    assert m.trans_sq_std_m2 == pytest.approx(std([t * t for t in trans]))
    assert m.rot_abs_mean_deg == pytest.approx(mean(rot))
    assert m.rot_abs_std_deg == pytest.approx(std(rot))
    assert m.rot_sq_mean_deg2 == pytest.approx(mean([r * r for r in rot]))
    assert m.rot_sq_std_deg2 == pytest.approx(std([r * r for r in rot]))


def test_the_relative_motion_is_taken_in_the_first_poses_frame() -> None:
    # Moving "left" in the world while facing +y is moving forward in the robot frame.
    rel = [Relation(3 * S, 4 * S, Pose2D(1.0, 0.0, 0.0))]
    assert evaluate_relations(TRAJECTORY, rel).trans_abs_mean_m == pytest.approx(0.0, abs=1e-12)
    wrong = [Relation(3 * S, 4 * S, Pose2D(0.0, 1.0, 0.0))]
    assert evaluate_relations(TRAJECTORY, wrong).trans_abs_mean_m == pytest.approx(math.sqrt(2))


def test_stamps_match_within_the_tolerance_only() -> None:
    rel = [Relation(1 * S + 400_000, 2 * S - 400_000, Pose2D(1.0, 0.0, 0.0))]
    assert evaluate_relations(TRAJECTORY, rel, tolerance_ns=500_000).matched == 1
    assert evaluate_relations(TRAJECTORY, rel, tolerance_ns=300_000).matched == 0
    empty = evaluate_relations(TRAJECTORY, rel, tolerance_ns=300_000)
    assert math.isnan(empty.trans_abs_mean_m) and empty.to_json_dict()["trans_abs_mean_m"] is None


poses = st.builds(
    Pose2D,
    st.floats(-50, 50),
    st.floats(-50, 50),
    st.floats(-math.pi, math.pi, exclude_max=True),
)


@settings(deadline=None)
@given(path=st.lists(poses, min_size=2, max_size=12), world=poses)
def test_metric_is_zero_for_the_true_trajectory_in_any_world_frame(path: list[Pose2D], world: Pose2D) -> None:
    truth = [(i * S, p) for i, p in enumerate(path)]
    rel = [Relation(i * S, (i + 1) * S, path[i + 1].relative_to(path[i])) for i in range(len(path) - 1)]
    moved = [(t, world.compose(p)) for t, p in truth]
    m = evaluate_relations(moved, rel)
    assert m.matched == len(rel)
    assert m.trans_abs_mean_m < 1e-9 and m.rot_abs_mean_deg < 1e-7


@settings(deadline=None)
@given(traj=st.lists(st.tuples(st.integers(0, 10**19), poses), max_size=20))
def test_tum_round_trip_is_exact_for_stamps_and_positions(
    tmp_path_factory: pytest.TempPathFactory, traj: list[tuple[int, Pose2D]]
) -> None:
    path = tmp_path_factory.mktemp("tum") / "t.tum"
    with path.open("w") as f:
        write_tum(f, traj)
    back = read_tum(path)
    assert [t for t, _ in back] == [t for t, _ in traj]
    for (_, a), (_, b) in zip(back, traj, strict=True):
        assert (a.x_m, a.y_m) == (b.x_m, b.y_m)
        assert math.isclose(math.remainder(a.theta_rad - b.theta_rad, 2 * math.pi), 0.0, abs_tol=1e-12)


def test_tum_lines_are_t_x_y_z_quaternion() -> None:
    out = io.StringIO()
    write_tum(out, [(976052905_167303000, Pose2D(1.5, -2.0, math.pi / 2))])
    fields = out.getvalue().split()
    assert fields[0] == "976052905.167303000"
    assert [float(v) for v in fields[1:]] == pytest.approx(
        [1.5, -2.0, 0.0, 0.0, 0.0, math.sqrt(0.5), math.sqrt(0.5)]
    )


@pytest.mark.parametrize(
    ("line", "message"),
    [
        ("1 2 3", "expected 8 fields"),
        ("1 2 a 0 0 0 0 0", "not a number"),
        ("1 2 inf 0 0 0 0 0", "non-finite"),
    ],
)
def test_bad_relations_lines_name_file_and_line(tmp_path: Path, line: str, message: str) -> None:
    path = tmp_path / "x.relations"
    path.write_text(relations_text() + "\n" + line + "\n")
    with pytest.raises(LogFormatError, match=rf"x\.relations:6: {message}"):
        read_relations(path)


def _with_long_relation(tmp_path: Path) -> Path:
    # Adds 1 -> 4 (3 s, 3 m driven): the estimate is (1, 2, 90 deg), the reference turned
    # 0.2 rad further, so its error is 0.2 rad and no translation.
    rel = tmp_path / "r.relations"
    rel.write_text(relations_text() + f"\n1.000000 4.000000 1.0 2.0 0.0 0.0 0.0 {math.pi / 2 + 0.2!r}\n")
    return rel


def test_by_length_splits_short_from_long_relations_by_time_and_by_distance(tmp_path: Path) -> None:
    relations = read_relations(_with_long_relation(tmp_path))
    for by, edge in (("time", 2.0), ("distance", 1.5)):
        short, long = evaluate_by_length(TRAJECTORY, relations, by, (edge,))
        assert (short.low, short.high, long.low, long.high) == (0.0, edge, edge, math.inf)
        assert (short.metrics.matched, long.metrics.matched) == (3, 1)
        assert short.metrics.trans_abs_mean_m == pytest.approx(0.1 / 3)
        assert short.metrics.rot_abs_mean_deg == pytest.approx(10 / 3)
        assert long.metrics.trans_abs_mean_m == pytest.approx(0.0, abs=1e-12)
        assert long.metrics.rot_abs_mean_deg == pytest.approx(math.degrees(0.2))
    # An empty bin reports nothing matched rather than failing.
    bins = evaluate_by_length(TRAJECTORY, relations, "time", (0.5, 2.0, 100.0))
    assert [b.metrics.matched for b in bins] == [0, 3, 1, 0]
    assert math.isnan(bins[0].metrics.trans_abs_mean_m)


@pytest.mark.parametrize("edges", [(2.0, 1.0), (0.0, 1.0), (1.0, 1.0), (math.inf,)])
def test_by_length_rejects_bad_edges(edges: tuple[float, ...]) -> None:
    with pytest.raises(ValueError, match="ascending positive"):
        evaluate_by_length(TRAJECTORY, [], "time", edges)
    with pytest.raises(ValueError, match="time' or 'distance"):
        evaluate_by_length(TRAJECTORY, [], "steps")
