"""Scan preprocessing: URG angles, error codes, the paper's rules, no-return policies."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mapping.grid import GridConfig, OccupancyGrid
from mapping.preprocess import PreprocessConfig, preprocess_scan, preprocess_urg, urg_steps_to_angles
from mapping.types import Beams, RangeScan
from server.bench import mapping as bench

STEP_RAD = 2 * math.pi / 1024
RAW = PreprocessConfig(noise_rules=False)


def urg(values: list[int], cfg: PreprocessConfig = RAW, first_step: int = 384, cluster: int = 1) -> Beams:
    return preprocess_urg(np.array(values), first_step, cluster, 7, cfg)


# --- angles ---------------------------------------------------------------------------------


def test_full_scan_angles() -> None:
    a = urg_steps_to_angles(44, 725, 1)
    assert a.shape == (682,)
    assert a[0] == pytest.approx((44 - 384) * STEP_RAD) and a[0] == pytest.approx(math.radians(-119.53125))
    assert a[340] == pytest.approx(0.0)  # step 384 points straight ahead
    assert a[-1] == pytest.approx((725 - 384) * STEP_RAD)
    np.testing.assert_allclose(np.diff(a), STEP_RAD)


def test_cluster_angles_sit_at_the_group_centre() -> None:
    a = urg_steps_to_angles(44, 725, 3)
    assert a.shape == (228,)  # the paper's 228-point replies
    assert a[0] == pytest.approx((45 - 384) * STEP_RAD)
    assert a[1] == pytest.approx((48 - 384) * STEP_RAD)
    assert a[-1] == pytest.approx((725 - 384) * STEP_RAD)  # the last group holds step 725 only
    b = urg_steps_to_angles(100, 103, 2)
    np.testing.assert_allclose(b, (np.array([100.5, 102.5]) - 384) * STEP_RAD)


@pytest.mark.parametrize(
    ("first", "last", "cluster"), [(10, 5, 1), (0, 769, 1), (-1, 10, 1), (44, 725, 0), (44, 725, 100)]
)
def test_bad_steps_or_cluster_are_rejected(first: int, last: int, cluster: int) -> None:
    with pytest.raises(ValueError, match="URG"):
        urg_steps_to_angles(first, last, cluster)


def test_preprocess_urg_uses_first_step_and_cluster() -> None:
    b = preprocess_urg(np.array([1000, 1000, 1000]), 44, 3, 5, RAW)
    np.testing.assert_allclose(b.angles_rad, (np.array([45, 48, 51]) - 384) * STEP_RAD)
    assert b.stamp_ns == 5
    with pytest.raises(ValueError, match="768"):
        preprocess_urg(np.full(300, 1000), 44, 3, 0, RAW)  # would run past step 768


# --- the rules -----------------------------------------------------------------------------


def test_values_below_20mm_are_error_codes_never_distances() -> None:
    b = urg([1000, 19, 1, 20, 0])
    np.testing.assert_allclose(b.ranges_m, [1.0, 0.02])
    assert b.hit.tolist() == [True, True]
    # Error codes never become free rays, unlike real "no echo" zeros.
    free = urg([1000, 19, 0, 5], PreprocessConfig(noise_rules=False, no_return="free"))
    np.testing.assert_allclose(free.ranges_m, [1.0, 4.0])
    assert free.hit.tolist() == [True, False]
    np.testing.assert_allclose(free.angles_rad, [0.0, 2 * STEP_RAD])


def test_out_of_range_rule_gives_free_rays_that_stop_at_the_echo() -> None:
    b = urg([4000, 4001, 5580, 300])
    np.testing.assert_allclose(b.ranges_m, [4.0, 4.001, 5.58, 0.3])
    assert b.hit.tolist() == [True, False, False, True]
    # out_of_range_free_mm caps the free ray; it never reaches past the reading.
    capped = urg([4500, 5580], PreprocessConfig(noise_rules=False, out_of_range_free_mm=5000))
    np.testing.assert_allclose(capped.ranges_m, [4.5, 5.0])
    assert not capped.hit.any()
    c = urg([4500], PreprocessConfig(noise_rules=False, d_th_mm=5000, out_of_range_free_mm=5500))
    assert c.hit.tolist() == [True] and c.ranges_m.tolist() == [4.5]


def test_noise_rule_one_fills_an_isolated_gap_with_the_neighbours_mean() -> None:
    b = urg([1000, 0, 2000, 3000], PreprocessConfig())
    np.testing.assert_allclose(b.ranges_m, [1.0, 1.5, 2.0, 3.0])
    assert b.hit.all()
    # Error codes count as "no reading" too.
    np.testing.assert_allclose(urg([1000, 7, 2000], PreprocessConfig()).ranges_m, [1.0, 1.5, 2.0])
    # A gap of two is not isolated.
    assert urg([1000, 0, 0, 2000], PreprocessConfig()).ranges_m.tolist() == [1.0, 2.0]


def test_noise_rule_two_removes_an_isolated_reading() -> None:
    b = urg([1000, 0, 0, 800, 0, 0, 1200], PreprocessConfig())
    assert b.ranges_m.tolist() == [1.0, 1.2]
    # The removed reading is not a free ray even under the "free" policy: it did echo.
    f = urg([1000, 0, 0, 800, 0, 0, 1200], PreprocessConfig(no_return="free"))
    assert f.ranges_m.tolist() == [1.0, 4.0, 4.0, 4.0, 4.0, 1.2]
    assert f.hit.tolist() == [True, False, False, False, False, True]
    np.testing.assert_allclose(f.angles_rad, np.array([0, 1, 2, 4, 5, 6]) * STEP_RAD)


def test_noise_rules_read_the_raw_scan_not_their_own_output() -> None:
    # 500 and 700 are isolated (rule 2); the 0 between them has two readings beside it (rule 1).
    b = urg([0, 500, 0, 700, 0], PreprocessConfig())
    assert b.ranges_m.tolist() == [0.6]
    np.testing.assert_allclose(b.angles_rad, [2 * STEP_RAD])
    # The first and last beams have one neighbour only: left alone.
    assert urg([800, 0, 0], PreprocessConfig()).ranges_m.tolist() == [0.8]


def test_no_return_policies() -> None:
    values = [1000, 0, 0, 0, 1200]
    skip = urg(values, PreprocessConfig(no_return="skip"))
    assert skip.ranges_m.tolist() == [1.0, 1.2]
    free = urg(values, PreprocessConfig(no_return="free", d_th_mm=3500))
    assert free.ranges_m.tolist() == [1.0, 3.5, 3.5, 3.5, 1.2]
    assert free.hit.tolist() == [True, False, False, False, True]


def test_margin_and_min_hit_range() -> None:
    b = urg([1000, 1100, 50, 1300, 1400], PreprocessConfig(noise_rules=False, margin_beams=1, min_hit_mm=100))
    assert b.ranges_m.tolist() == [1.1, 1.3]
    assert urg([1000] * 3, PreprocessConfig(margin_beams=5)).ranges_m.size == 0


@settings(max_examples=200, deadline=None)
@given(
    values=st.lists(
        st.one_of(st.integers(0, 19), st.integers(20, 5600), st.just(0)), min_size=0, max_size=300
    ),
    noise=st.booleans(),
    policy=st.sampled_from(["skip", "free"]),
)
def test_any_scan_gives_consistent_beams(values: list[int], noise: bool, policy: str) -> None:
    cfg = PreprocessConfig(noise_rules=noise, no_return=policy)  # type: ignore[arg-type]
    b = preprocess_urg(np.array(values, dtype=np.int64), 44, 1, 0, cfg)
    n = b.angles_rad.shape[0]
    assert b.ranges_m.shape == (n,) and b.hit.shape == (n,) and n <= len(values)
    all_angles = urg_steps_to_angles(44, 44 + max(len(values), 1) - 1, 1)
    assert np.isin(b.angles_rad, all_angles).all() and (np.diff(b.angles_rad) > 0).all()
    assert (b.ranges_m[b.hit] >= 0.02).all() and (b.ranges_m[b.hit] <= 4.0).all()
    # A free ray is a no-echo ray to d_th or a far reading's ray to that reading.
    free = b.ranges_m[~b.hit]
    assert ((free == 4.0) | ((free > 4.0) & (free <= 5.6))).all()
    if not noise and policy == "skip":
        assert n == sum(v >= 20 for v in values)
        assert b.hit.sum() == sum(20 <= v <= 4000 for v in values)
        np.testing.assert_allclose(free, [v / 1000 for v in values if v > 4000])


def test_bad_urg_input_is_rejected() -> None:
    with pytest.raises(ValueError, match="finite"):
        preprocess_urg(np.array([1.0, math.nan]), 44, 1, 0)
    with pytest.raises(ValueError, match="finite"):
        preprocess_urg(np.array([-5]), 44, 1, 0)
    with pytest.raises(ValueError, match="1-D"):
        preprocess_urg(np.zeros((2, 2)), 44, 1, 0)
    assert preprocess_urg(np.array([], dtype=np.uint32), 44, 1, 0).ranges_m.size == 0


@pytest.mark.parametrize(
    ("kwargs", "key"),
    [({"d_th_mm": 0}, "d_th_mm"), ({"no_return": "maybe"}, "no_return"),
     ({"margin_beams": -1}, "margin_beams"), ({"min_valid_mm": math.nan}, "min_valid_mm"),
     ({"generic_d_th_m": -1.0}, "generic_d_th_m")],
)  # fmt: skip
def test_config_errors_name_the_key(kwargs: dict[str, object], key: str) -> None:
    with pytest.raises(ValueError, match=f"^{key}:"):
        PreprocessConfig(**kwargs)  # type: ignore[arg-type]


# --- generic lasers ------------------------------------------------------------------------


def sick(ranges: list[float], valid: list[bool] | None = None) -> RangeScan:
    n = len(ranges)
    return RangeScan(
        11,
        np.linspace(-math.pi / 2, math.pi / 2, n),
        np.array(ranges),
        np.array(valid if valid is not None else [True] * n),
        80.0,
    )


def test_generic_scan_in_metres_with_max_range_as_no_echo() -> None:
    scan = sick([1.0, 80.0, 12.5, 0.0, 2.0, 2.5], [True, True, True, False, True, True])
    b = preprocess_scan(scan, PreprocessConfig(noise_rules=False))
    assert b.ranges_m.tolist() == [1.0, 12.5, 2.0, 2.5] and b.hit.all() and b.stamp_ns == 11
    np.testing.assert_allclose(b.angles_rad, scan.angles_rad[[0, 2, 4, 5]])
    free = preprocess_scan(scan, PreprocessConfig(noise_rules=False, no_return="free"))
    assert free.ranges_m.tolist() == [1.0, 4.0, 12.5, 4.0, 2.0, 2.5]
    assert free.hit.tolist() == [True, False, True, False, True, True]
    # The out-of-range rule only with an explicit generic threshold.
    far = preprocess_scan(scan, PreprocessConfig(noise_rules=False, generic_d_th_m=10.0))
    assert far.ranges_m.tolist() == [1.0, 5.6, 2.0, 2.5] and far.hit.tolist() == [True, False, True, True]
    # The noise rules apply as for the URG, but a max-range beam between two readings is a
    # no-return and stays one (the URG's fill rule is for dropouts, not for open space).
    noisy = preprocess_scan(sick([1.0, 80.0, 3.0, 3.0]))
    assert noisy.ranges_m.tolist() == [1.0, 3.0, 3.0]
    lone = preprocess_scan(sick([1.0, 80.0, 3.0, 80.0, 2.0, 2.0]))
    assert lone.ranges_m.tolist() == [1.0, 2.0, 2.0]  # the lone 3.0 is still dropped


def test_bad_generic_scan_is_rejected() -> None:
    bad = RangeScan(0, np.zeros(3), np.zeros(2), np.ones(3, dtype=np.bool_), 80.0)
    with pytest.raises(ValueError, match="equally long"):
        preprocess_scan(bad)
    nan_angles = RangeScan(0, np.array([math.nan]), np.ones(1), np.ones(1, dtype=np.bool_), 80.0)
    with pytest.raises(ValueError, match="finite"):
        preprocess_scan(nan_angles)
    # A non-finite range is simply no reading.
    inf_range = RangeScan(0, np.zeros(1), np.array([math.inf]), np.ones(1, dtype=np.bool_), 80.0)
    assert preprocess_scan(inf_range).ranges_m.size == 0


# --- the default, on real data --------------------------------------------------------------


@pytest.mark.data
def test_free_policy_erases_walls_on_exp2(shared_data: Path) -> None:
    path = shared_data / "breezyslam-mines" / "exp2.dat"
    if not path.is_file():
        pytest.skip("exp2.dat not in the shared data")
    poses, _ = bench.load_exp2(path)
    records = list(bench._records(path))
    occupied = {}
    for policy in ("skip", "free"):
        cfg = PreprocessConfig(no_return=policy)  # type: ignore[arg-type]
        grid = OccupancyGrid(GridConfig(width_cells=800, height_cells=800, resolution_m=0.05))
        for pose, (stamp, _, _, ranges) in zip(poses, records, strict=True):
            grid.integrate(pose, preprocess_urg(ranges, 44, 1, stamp, cfg))
        occupied[policy] = int((grid.occupancy() >= 65).sum())
    assert PreprocessConfig().no_return == "skip"
    assert occupied["skip"] > 2000
    assert occupied["free"] < 0.4 * occupied["skip"]
