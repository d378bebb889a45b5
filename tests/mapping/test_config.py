"""Robot config: defaults, TOML loading, errors that name the key, presets."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mapping.config import (
    FORMAT_PRESETS,
    PRESETS,
    ConfigError,
    RobotConfig,
    load_robot_config,
    robot_config_from_dict,
    robot_config_to_dict,
)
from tests.util import REPO_ROOT

EXAMPLE = REPO_ROOT / "docs" / "robot.example.toml"


def test_defaults_are_the_papers_but_the_pose_is_scan_matched() -> None:
    cfg = robot_config_from_dict({})
    assert (cfg.grid.width_cells, cfg.grid.height_cells, cfg.grid.resolution_m) == (480, 360, 0.2)
    assert cfg.grid.p_init == 0.5
    assert (cfg.laser_mount.x_m, cfg.laser_mount.y_m, cfg.laser_mount.yaw_rad) == (0.3, 0.0, 0.0)
    # Drift-free by default; the paper's "fused" stays selectable.
    assert cfg.pose_source == "scanmatch"
    assert robot_config_from_dict({"pose_source": "fused"}).pose_source == "fused"
    assert cfg == RobotConfig()


def test_example_file_documents_every_key_with_its_default(tmp_path: Path) -> None:
    loaded = load_robot_config(EXAMPLE)
    assert loaded == RobotConfig()
    text = EXAMPLE.read_text()
    for section in ("kinematics", "fusion", "laser_mount", "preprocess", "grid"):
        assert f"[{section}]" in text
        for f in dataclasses.fields(getattr(RobotConfig(), section)):
            assert f"{f.name} =" in text, f"{section}.{f.name} is not documented in the example"


def test_toml_values_are_read(tmp_path: Path) -> None:
    path = tmp_path / "robot.toml"
    path.write_text(
        'pose_source = "odometry"\n'
        "[kinematics]\nwheel_radius_m = 0.09\nslip_left = 0.1\n"
        '[grid]\nwidth_cells = 100\nresolution_m = 1\ngrowth = "grow"\norigin_x_m = -5\n'
        "[scanmatch]\nwindow_m = 0.5\n"
    )
    cfg = load_robot_config(path)
    assert cfg.pose_source == "odometry"
    assert cfg.kinematics.wheel_radius_m == 0.09 and cfg.kinematics.slip_left == 0.1
    assert cfg.grid.width_cells == 100 and cfg.grid.resolution_m == 1.0
    assert isinstance(cfg.grid.resolution_m, float)
    assert cfg.grid.growth == "grow" and cfg.grid.origin_x_m == -5.0
    assert cfg.scanmatch == {"window_m": 0.5}


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (
            {"kinematics": {"wheel_radius_m": -1}},
            "kinematics.wheel_radius_m: expected a positive number, got -1",
        ),
        (
            {"kinematics": {"wheel_radius_m": "big"}},
            "kinematics.wheel_radius_m: expected a number, got 'big'",
        ),
        (
            {"kinematics": {"encoder_ticks_per_rev": 2.5}},
            "kinematics.encoder_ticks_per_rev: expected an integer",
        ),
        ({"kinematics": {"slip_right": 1.5}}, "kinematics.slip_right"),
        ({"fusion": {"compass_weight": 2}}, "fusion.compass_weight"),
        ({"grid": {"resolution_m": 0}}, "grid.resolution_m: expected a positive number, got 0"),
        ({"grid": {"p_hit": 0.3}}, "grid.p_hit"),
        ({"grid": {"growth": "sideways"}}, "grid.growth: expected one of 'fixed', 'grow'"),
        ({"grid": {"cell_size": 1}}, "grid.cell_size: unknown key"),
        ({"preprocess": {"noise_rules": 1}}, "preprocess.noise_rules: expected true or false"),
        ({"preprocess": {"no_return": "maybe"}}, "preprocess.no_return"),
        ({"laser_mount": {"x_m": [1]}}, "laser_mount.x_m: expected a number"),
        ({"laser_mount": 3}, "laser_mount: expected a table"),
        ({"pose_source": "gps"}, "pose_source: expected one of 'odometry', 'fused', 'scanmatch'"),
        ({"wheels": {}}, "wheels: unknown key"),
        ({"scanmatch": 5}, "scanmatch: expected a table"),
        ({"kinematics": {"tread_m": float("nan")}}, "kinematics.tread_m: expected a finite number, got nan"),
        ({"laser_mount": {"x_m": float("inf")}}, "laser_mount.x_m: expected a finite number, got inf"),
        (
            {"kinematics": {"encoder_ticks_per_rev": True}},
            "kinematics.encoder_ticks_per_rev: expected an integer",
        ),
    ],
)
def test_bad_values_name_the_key(data: dict[str, Any], message: str) -> None:
    with pytest.raises(ConfigError) as exc:
        robot_config_from_dict(data)
    assert str(exc.value).startswith(message)


def test_file_errors_name_the_file_and_key(tmp_path: Path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text("[kinematics]\nwheel_radius_m = -1\n")
    with pytest.raises(
        ConfigError, match=r"bad\.toml: kinematics\.wheel_radius_m: expected a positive number"
    ):
        load_robot_config(path)
    path.write_text("[kinematics\n")
    with pytest.raises(ConfigError, match="not a valid TOML file"):
        load_robot_config(path)
    with pytest.raises(ConfigError, match="cannot read"):
        load_robot_config(tmp_path / "missing.toml")


def test_presets_are_valid_and_a_file_overrides_them(tmp_path: Path) -> None:
    for name in PRESETS:
        robot_config_from_dict({}, preset=name)
    assert set(FORMAT_PRESETS.values()) <= set(PRESETS)
    mines = robot_config_from_dict({}, preset="breezyslam")
    assert mines.kinematics.wheel_radius_m == 0.077
    assert mines.kinematics.effective_tread_m == pytest.approx(0.33)
    assert mines.kinematics.encoder_ticks_per_rev == 2000
    assert mines.laser_mount.x_m == 0.145
    freiburg = robot_config_from_dict({}, preset="freiburg")
    assert freiburg.laser_mount.x_m == 0.0
    assert freiburg.grid.resolution_m == 0.05 and freiburg.grid.growth == "grow"
    path = tmp_path / "o.toml"
    path.write_text("[kinematics]\nwheel_radius_m = 0.08\n")
    merged = load_robot_config(path, preset="breezyslam")
    # Only the named key changes; the rest of the preset's table stays.
    assert merged.kinematics.wheel_radius_m == 0.08
    assert merged.kinematics.tread_m == 0.33
    with pytest.raises(ConfigError, match="unknown preset"):
        robot_config_from_dict({}, preset="nope")


@pytest.mark.parametrize("preset", ["paper", "breezyslam", "freiburg"])
def test_config_round_trips_through_plain_tables(preset: str) -> None:
    import json

    config = robot_config_from_dict({"pose_source": "scanmatch"}, preset=preset)
    tables = json.loads(json.dumps(robot_config_to_dict(config)))
    assert robot_config_from_dict(tables) == config


# ---------------------------------------------------------------- random tables

_ANY = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=6),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=6), inner, max_size=3),
    max_leaves=8,
)


def _section_tables(section: type[Any]) -> st.SearchStrategy[dict[str, Any]]:
    """Tables with the section's real keys and any values (small numbers are likely valid)."""
    leaf = _ANY | st.floats(-1.0, 2.0) | st.integers(-2, 2000) | st.sampled_from(["grow", "fixed", "free"])
    return st.fixed_dictionaries({}, optional={f.name: leaf for f in dataclasses.fields(section)})


_SECTIONS = {f.name: type(getattr(RobotConfig(), f.name)) for f in dataclasses.fields(RobotConfig)}
_ROBOT_TABLES = st.fixed_dictionaries(
    {},
    optional={
        name: (_section_tables(cls) if dataclasses.is_dataclass(cls) else _ANY) | _ANY
        for name, cls in _SECTIONS.items()
    },
)


@settings(max_examples=300, deadline=None)
@given(table=_ROBOT_TABLES | _ANY)
def test_random_tables_raise_only_config_errors(table: Any) -> None:
    try:
        cfg = robot_config_from_dict(table)
    except ConfigError as exc:
        message = str(exc)
        assert isinstance(table, dict) or message.startswith("(top level): ")
        assert len(message) < 400
        return
    # The typed sections round-trip; ``scanmatch`` is a free-form table checked by its user.
    back = robot_config_from_dict(robot_config_to_dict(cfg))
    assert dataclasses.replace(back, scanmatch=cfg.scanmatch) == cfg


@settings(max_examples=100, deadline=None)
@given(
    wheel_radius_m=st.floats(0.01, 1.0),
    ticks=st.integers(1, 100_000),
    p_hit=st.floats(0.51, 0.99),
    width=st.integers(1, 2000),
    growth=st.sampled_from(["fixed", "grow"]),
    origin=st.none() | st.floats(-1e3, 1e3) | st.integers(-100, 100),
    pose_source=st.sampled_from(["odometry", "fused", "scanmatch"]),
)
def test_valid_tables_round_trip(
    wheel_radius_m: float, ticks: int, p_hit: float, width: int, growth: str, origin: Any, pose_source: str
) -> None:
    grid: dict[str, Any] = {"p_hit": p_hit, "width_cells": width, "growth": growth}
    if origin is not None:
        grid["origin_x_m"] = origin
    table = {
        "kinematics": {"wheel_radius_m": wheel_radius_m, "encoder_ticks_per_rev": ticks},
        "grid": grid,
        "pose_source": pose_source,
    }
    cfg = robot_config_from_dict(table)
    assert (cfg.kinematics.wheel_radius_m, cfg.kinematics.encoder_ticks_per_rev) == (wheel_radius_m, ticks)
    assert (cfg.grid.p_hit, cfg.grid.width_cells, cfg.grid.growth) == (p_hit, width, growth)
    assert cfg.grid.origin_x_m == origin and cfg.pose_source == pose_source
    assert robot_config_from_dict(robot_config_to_dict(cfg)) == cfg


def test_quoted_values_are_cut() -> None:
    huge = "z" * 100_000
    for table in (
        {"grid": {"growth": huge}},
        {"grid": {huge: 1}},
        {"pose_source": [huge]},
        {"grid": {"width_cells": 10**400}},
    ):
        with pytest.raises(ConfigError) as exc:
            robot_config_from_dict(table)
        assert len(str(exc.value)) < 250 and "..." in str(exc.value)
    with pytest.raises(ConfigError) as exc:
        robot_config_from_dict({}, preset=huge)
    assert len(str(exc.value)) < 250
