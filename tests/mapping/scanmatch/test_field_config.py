"""The likelihood field (profile, growth, lookups) and the settings' validation."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mapping.scanmatch.config import ScanMatchConfig, ScanMatchConfigError, scanmatch_config_from_dict
from mapping.scanmatch.field import LikelihoodField


def _cell_value(field: LikelihoodField, x_m: float, y_m: float) -> float:
    c = math.floor((x_m - field.origin_x_m) / field.resolution_m)
    r = math.floor((y_m - field.origin_y_m) / field.resolution_m)
    return float(field.values[r, c])


def test_a_hit_peaks_at_its_cell_and_falls_off_as_a_gaussian() -> None:
    field = LikelihoodField(0.05, 0.05, size_m=4.0)
    field.add_points(np.array([0.025]), np.array([0.025]))  # the centre of a cell
    assert _cell_value(field, 0.025, 0.025) == pytest.approx(1.0)
    # One cell east: exp(-0.05^2 / (2 * 0.05^2)) = exp(-0.5).
    assert _cell_value(field, 0.075, 0.025) == pytest.approx(math.exp(-0.5), rel=1e-5)
    # Rows are y: one cell north is the same value, and beyond 3 sigma it is 0.
    assert _cell_value(field, 0.025, 0.075) == pytest.approx(math.exp(-0.5), rel=1e-5)
    assert _cell_value(field, 0.025 + 0.25, 0.025) == 0.0
    # Overlapping hits keep the maximum, not the sum.
    field.add_points(np.array([0.075]), np.array([0.025]))
    assert float(field.values.max()) == pytest.approx(1.0)


@settings(max_examples=25, deadline=None)
@given(x=st.floats(-25, 25), y=st.floats(-25, 25))
def test_growth_keeps_old_hits_in_place(x: float, y: float) -> None:
    field = LikelihoodField(0.05, 0.05, size_m=4.0)
    field.add_points(np.array([0.525]), np.array([-0.475]))
    field.add_points(np.array([x]), np.array([y]))
    assert _cell_value(field, 0.525, -0.475) == pytest.approx(1.0)
    assert field.mean_value(np.array([x]), np.array([y])) > 0.6  # a hit is on its own peak
    assert field.points_added == 2


def test_growth_beyond_the_cell_limit_drops_the_points() -> None:
    field = LikelihoodField(0.05, 0.05, size_m=4.0, max_cells=200_000)
    field.add_points(np.array([500.0, 0.0, np.nan]), np.array([0.0, 0.0, 0.0]))
    assert field.points_dropped == 3  # the NaN, then both others (one far point sinks the batch)
    assert field.values.shape == (80, 80)
    assert field.mean_value(np.array([500.0]), np.array([0.0])) == 0.0


def test_defaults_are_valid_and_dict_overrides_apply() -> None:
    assert scanmatch_config_from_dict(None) == ScanMatchConfig()
    cfg = scanmatch_config_from_dict({"resolution_m": 0.1, "local_keyframes": 20.0, "loop_closure": False})
    assert cfg.resolution_m == 0.1 and cfg.local_keyframes == 20 and cfg.loop_closure is False


@pytest.mark.parametrize(
    ("table", "key"),
    [
        ({"resoluton_m": 0.05}, "resoluton_m"),
        ({"sigma_m": 0.0}, "sigma_m"),
        ({"sigma_m": "wide"}, "sigma_m"),
        ({"odom_xy_per_m": -1.0}, "odom_xy_per_m"),
        ({"local_keyframes": 2.5}, "local_keyframes"),
        ({"loop_closure": 1}, "loop_closure"),
        ({"resolution_m": 0.001}, "resolution_m"),
        ({"search_xy_m": 50.0}, "search_xy_m"),
        ({"max_range_m": 0.05}, "max_range_m"),
        ({"gn_iterations": float("nan")}, "gn_iterations"),
        ({"loop_search_theta_rad": 3.5}, "loop_search_theta_rad"),
        ({"loop_basin_m": 0.0}, "loop_basin_m"),
        ({"loop_min_uniqueness": 1.5}, "loop_min_uniqueness"),
        ({"loop_reverse_check": "yes"}, "loop_reverse_check"),
    ],
)
def test_bad_settings_name_the_key(table: dict[str, object], key: str) -> None:
    with pytest.raises(ScanMatchConfigError, match=key):
        scanmatch_config_from_dict(table)


_ANY = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=6),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=6), inner, max_size=3),
    max_leaves=8,
)
_NAMES = [f.name for f in dataclasses.fields(ScanMatchConfig)]


@settings(max_examples=200, deadline=None)
@given(
    table=st.dictionaries(
        st.sampled_from(_NAMES) | st.text(max_size=8),
        _ANY | st.floats(0.0, 1.0) | st.integers(0, 50),
        max_size=4,
    )
    | _ANY
)
def test_random_tables_raise_only_scanmatch_errors(table: Any) -> None:
    try:
        cfg = scanmatch_config_from_dict(table)
    except ScanMatchConfigError as exc:
        assert str(exc).startswith("scanmatch") and len(str(exc)) < 400
        return
    assert scanmatch_config_from_dict(dataclasses.asdict(cfg)) == cfg  # valid tables round-trip


def test_strict_types_and_cut_values() -> None:
    with pytest.raises(ScanMatchConfigError, match=r"scanmatch\.sigma_m: expected a number, got '0\.1'"):
        scanmatch_config_from_dict({"sigma_m": "0.1"})
    with pytest.raises(ScanMatchConfigError, match=r"scanmatch\.sigma_m: expected a finite number, got inf"):
        scanmatch_config_from_dict({"sigma_m": math.inf})
    for table in ({"w" * 10_000: 1}, {"local_keyframes": -(10**100)}, {"odom_xy_per_m": -(10**400)}):
        with pytest.raises(ScanMatchConfigError) as exc:
            scanmatch_config_from_dict(table)
        assert len(str(exc.value)) < 120 and "..." in str(exc.value)
