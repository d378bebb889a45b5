"""Navigator value types."""

from __future__ import annotations

import math

import pytest

from mapping.planning.nav_types import Goal


def test_goal_validation() -> None:
    with pytest.raises(ValueError, match="finite"):
        Goal(math.nan, 0.0)
    with pytest.raises(ValueError, match="heading"):
        Goal(0.0, 0.0, math.inf)


def test_a_goal_without_heading_accepts_any() -> None:
    assert Goal(1.0, 2.0).theta_rad is None
