"""Regression guard on real data: the first 2000 scans of the Freiburg Intel log.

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

from pathlib import Path

import pytest

from mapping.evaluate import evaluate_relations, read_relations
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
