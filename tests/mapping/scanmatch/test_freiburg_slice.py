"""Regression guards on real data: slices of the Freiburg Intel and MIT CSAIL logs.

How the bound was measured (2026-12-12, commit 002702a, the shared 2-core machine):
``run_source(intel.sort.bag, max_scans=2000)``, i.e. the ``scanmatch`` source with
default settings and the ``freiburg`` preset, events ordered as ``replay`` orders them,
scored with ``mapping.evaluate.evaluate_relations`` on the optimised trajectory. 246
relations fall inside the slice (some are loop relations). Mean absolute translational
error 0.0229 m, rotational 0.251 deg; re-checked at a6f818f: 0.0231 m, 0.238 deg. Raw
odometry on the same slice scores 0.220 m and 3.99 deg. The bounds leave about 25 %
headroom for numerical noise; a real regression (a broken loop closure or matcher)
costs far more.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from mapping.evaluate import evaluate_relations, read_relations
from mapping.types import wrap_angle
from server.bench.scanmatch import run_source

pytestmark = pytest.mark.data

SLICE_SCANS = 2000
TRANS_BOUND_M = 0.029
ROT_BOUND_DEG = 0.32


def test_intel_slice_relations_error_stays_under_the_recorded_bound(shared_data: Path) -> None:
    folder = shared_data / "freiburg-slam-benchmark"
    bag = folder / "intel.sort.bag"
    if not bag.is_file():
        pytest.skip(f"{bag} not found")
    run = run_source(bag, max_scans=SLICE_SCANS)
    assert len(run.live) == SLICE_SCANS
    assert [s for s, _ in run.optimized] == [s for s, _ in run.live]
    metrics = evaluate_relations(run.optimized, read_relations(folder / "intel.relations"))
    assert metrics.matched >= 240
    assert metrics.trans_abs_mean_m <= TRANS_BOUND_M
    assert metrics.rot_abs_mean_deg <= ROT_BOUND_DEG


# --- MIT CSAIL: odometry that freezes and then catches up in one jump ---------------------
#
# How the bound was measured (2026-12-16, branch scanmatch after 4b20575, the shared
# 2-core machine under load): ``run_source(mit-csail.sort.bag, max_scans=1000)`` with the
# default settings and the ``freiburg`` preset, scored with ``evaluate_relations`` on the
# optimised trajectory: 552 relations, mean absolute translational error 0.0294 m,
# rotational 0.373 deg. Before the second (constant-velocity) prior the same slice scored
# several metres: at scan 325 the odometry, frozen for four scans while the robot turned,
# jumps by 50 deg, and the matcher counted that turn twice. Bounds with ~25 % headroom.

MIT_SLICE_SCANS = 1000
MIT_TRANS_BOUND_M = 0.037
MIT_ROT_BOUND_DEG = 0.47


def test_mit_csail_slice_relations_error_stays_under_the_recorded_bound(shared_data: Path) -> None:
    folder = shared_data / "freiburg-slam-benchmark"
    bag = folder / "mit-csail.sort.bag"
    if not bag.is_file():
        pytest.skip(f"{bag} not found")
    run = run_source(bag, max_scans=MIT_SLICE_SCANS)
    assert len(run.live) == MIT_SLICE_SCANS
    metrics = evaluate_relations(run.optimized, read_relations(folder / "mit-csail.relations"))
    assert metrics.matched >= 540
    assert metrics.trans_abs_mean_m <= MIT_TRANS_BOUND_M
    assert metrics.rot_abs_mean_deg <= MIT_ROT_BOUND_DEG


def test_carmen_and_bag_of_the_same_log_give_the_same_trajectory(shared_data: Path) -> None:
    folder = shared_data / "freiburg-slam-benchmark"
    bag, clf = folder / "mit-csail.sort.bag", folder / "mit-csail.clf"
    if not (bag.is_file() and clf.is_file()):
        pytest.skip(f"{bag} or {clf} not found")
    # 400 scans include the first odometry freeze (scans 320-325).
    a = run_source(bag, max_scans=400).optimized
    b = run_source(clf, max_scans=400).optimized
    assert len(a) == len(b) == 400
    for (sa, pa), (sb, pb) in zip(a, b, strict=True):
        assert abs(sa - sb) < 1_000  # the bag's ns stamps are the .clf's microseconds, rounded
        assert math.hypot(pa.x_m - pb.x_m, pa.y_m - pb.y_m) <= 0.001
        assert abs(wrap_angle(pa.theta_rad - pb.theta_rad)) <= math.radians(0.01)
