"""Scan matching for a drift-free pose (pose source ``scanmatch``).

Layers, bottom up: ``field`` (the matcher's likelihood field), ``correlative`` (Olson-style
window search), ``gauss_newton`` (Hector-style refinement with the odometry prior),
``matcher`` (the three together, covariance from the sampled posterior), ``motion``
(the odometry prior's noise), ``global_search`` (branch-and-bound over a whole grid and
every heading, with the runner-up for uniqueness; also for localisation in a known map),
``loop_closure`` (the checked wide search), ``posegraph`` (sparse Gauss-Newton) +
``graph_slam`` (keyframes, local map, loop closures), ``source`` (the ``PoseSource``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from mapping.scanmatch.config import ScanMatchConfig, ScanMatchConfigError, scanmatch_config_from_dict
from mapping.scanmatch.source import ScanMatchSource

if TYPE_CHECKING:
    from mapping.config import RobotConfig
    from mapping.pose import PoseSource

__all__ = [
    "ScanMatchConfig",
    "ScanMatchConfigError",
    "ScanMatchSource",
    "make_scanmatch_source",
    "scanmatch_config_from_dict",
]


def make_scanmatch_source(
    config: RobotConfig, inner: PoseSource, keep_trajectory: bool = True
) -> ScanMatchSource:
    """Build the ``scanmatch`` pose source from ``config.scanmatch`` around ``inner``
    (``keep_trajectory``: see :class:`ScanMatchSource`).

    Raises:
        ConfigError: a ``scanmatch`` setting is unknown or out of range.
    """
    from mapping.config import ConfigError

    try:
        sm = scanmatch_config_from_dict(config.scanmatch)
    except ScanMatchConfigError as exc:
        raise ConfigError(str(exc)) from exc
    return ScanMatchSource(sm, inner, keep_trajectory)
