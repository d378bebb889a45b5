"""The typed robot configuration, loaded from TOML.

One :class:`RobotConfig` holds every robot parameter the mapping core uses. Each section is
a frozen dataclass owned by the module that uses it; this module only aggregates them and
turns a TOML document (or a dict) into them through ``mapping.config_schema`` (pydantic),
strictly: a value of the wrong type, a value out of range, or a key nobody knows raises
:class:`ConfigError` whose message starts with the dotted key
(``kinematics.wheel_radius_m: expected a positive number, got -1``).
Missing keys take the paper's defaults where it gives them (grid 480 x 360 at 0.2 m,
p_init 0.5, laser 0.3 m ahead of the centre). ``docs/robot.example.toml`` documents every key.

Presets (:data:`PRESETS`) give sensible defaults for the logs we replay; a user file is
merged on top of a preset key by key.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import tomllib
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from mapping.config_schema import build, quote
from mapping.frames import LaserMount
from mapping.fusion import FusionConfig
from mapping.grid_config import GridConfig
from mapping.kinematics import KinematicsConfig
from mapping.preprocess import PreprocessConfig

PoseSourceName = Literal["odometry", "fused", "scanmatch"]
POSE_SOURCES: tuple[str, ...] = typing.get_args(PoseSourceName)


class ConfigError(ValueError):
    """A robot configuration value is missing, of the wrong type, out of range or unknown."""


@dataclass(frozen=True)
class RobotConfig:
    """Every robot parameter of the mapping core.

    ``scanmatch`` is passed through untouched to the scan matcher (``mapping.scanmatch``),
    which validates its own table.
    """

    kinematics: KinematicsConfig = field(default_factory=KinematicsConfig)
    fusion: FusionConfig = field(default_factory=FusionConfig)
    laser_mount: LaserMount = field(default_factory=LaserMount)
    preprocess: PreprocessConfig = field(default_factory=PreprocessConfig)
    grid: GridConfig = field(default_factory=GridConfig)
    pose_source: PoseSourceName = "scanmatch"
    scanmatch: dict[str, Any] = field(default_factory=dict)


# Fields of the aggregated sections that must be strictly positive. The sections' own
# checks (``__post_init__``) cover their invariants; this covers sections without one.
_POSITIVE_FIELDS = ("resolution_m", "width_cells", "height_cells", "tile_size", "d_th_mm", "max_range_mm")


@functools.cache  # the same constraint objects each call: config_schema caches its models by them
def _field_metadata() -> dict[str, tuple[Any, ...]]:
    from pydantic import Field

    return {name: (Field(gt=0),) for name in _POSITIVE_FIELDS}


def robot_config_to_dict(config: RobotConfig) -> dict[str, Any]:
    """The configuration as plain tables (None values left out, as TOML has no null), such
    that ``robot_config_from_dict(robot_config_to_dict(c)) == c``; recordings store it."""

    def clean(value: Any) -> Any:
        if isinstance(value, dict):
            return {k: clean(v) for k, v in value.items() if v is not None}
        if isinstance(value, list | tuple):
            return [clean(v) for v in value]
        if isinstance(value, enum.Enum):
            return value.value
        return value

    return typing.cast(dict[str, Any], clean(dataclasses.asdict(config)))


def robot_config_from_dict(data: Mapping[str, Any], *, preset: str | None = None) -> RobotConfig:
    """Build a :class:`RobotConfig` from nested mappings (the shape of the TOML file).

    Args:
        data: the settings; tables are merged key by key over the preset's.
        preset: name in :data:`PRESETS` to start from, or None for the plain defaults.

    Raises:
        ConfigError: naming the first offending key.
    """
    if not isinstance(data, Mapping):
        raise ConfigError(f"(top level): expected a table, got {quote(data)}")
    base: dict[str, Any] = {}
    if preset is not None:
        if preset not in PRESETS:
            raise ConfigError(f"preset: unknown preset {quote(preset)} (known: {', '.join(sorted(PRESETS))})")
        base = PRESETS[preset]
    return build(RobotConfig, merge_tables(base, data), ConfigError, field_metadata=_field_metadata())


def load_robot_config(path: str | Path, *, preset: str | None = None) -> RobotConfig:
    """Read a TOML robot configuration file.

    Raises:
        ConfigError: the file is unreadable, not TOML, or holds a bad value (named by key).
    """
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8")
        data = tomllib.loads(text)
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read the robot config: {exc.strerror or exc}") from exc
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"{path}: not a valid TOML file: {exc}") from exc
    try:
        return robot_config_from_dict(data, preset=preset)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from exc


def merge_tables(base: Mapping[str, Any], override: Mapping[str, Any]) -> dict[str, Any]:
    """Deep-merge two nested mappings; ``override`` wins, tables merge key by key.

    The ``scanmatch`` passthrough merges like any table.
    """
    out: dict[str, Any] = dict(base)
    for key, value in override.items():
        current = out.get(key)
        if isinstance(current, Mapping) and isinstance(value, Mapping):
            out[key] = merge_tables(current, value)
        else:
            out[key] = value
    return out


#: Defaults for the logs ``amr-console replay`` reads, keyed by preset name.
#: ``breezyslam``: the Mines robot of BreezySLAM (r = 77 mm, half axle 165 mm, 2000 ticks per
#: revolution, URG-04LX 145 mm ahead of the axle centre; its demos map at 40 mm per cell).
#: ``freiburg``: the Kuemmerle et al. benchmark logs: odometry already integrated to poses,
#: laser at the robot centre, a 0.05 m grid that grows as the robot explores.
PRESETS: dict[str, dict[str, Any]] = {
    "paper": {},
    "breezyslam": {
        "kinematics": {
            "wheel_radius_m": 0.077,
            "encoder_ticks_per_rev": 2000,
            "tread_m": 0.330,
        },
        "laser_mount": {"x_m": 0.145, "y_m": 0.0, "yaw_rad": 0.0},
        "grid": {"resolution_m": 0.05, "width_cells": 640, "height_cells": 640, "growth": "grow"},
        "pose_source": "odometry",
    },
    "freiburg": {
        "laser_mount": {"x_m": 0.0, "y_m": 0.0, "yaw_rad": 0.0},
        "grid": {"resolution_m": 0.05, "width_cells": 640, "height_cells": 640, "growth": "grow"},
        "pose_source": "odometry",
    },
}

#: Which preset ``replay`` starts from for each log format ``open_log`` detects.
FORMAT_PRESETS: dict[str, str] = {
    "breezyslam": "breezyslam",
    "rosbag": "freiburg",
    "carmen": "freiburg",
    "mcap": "paper",
}
