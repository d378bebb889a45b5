"""Suite-wide fixtures and the Hypothesis profile."""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

from tests.util import shared_data_dir

# Example generation and test bodies share two cores with servers, browsers and emulators:
# timing-based health checks and per-example deadlines would fail on load, not on bugs.
settings.register_profile(
    "amr", deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.differing_executors]
)
settings.load_profile("amr")


@pytest.fixture
def shared_data() -> Path:
    """The shared real-log folder; skips the test when it is absent."""
    path = shared_data_dir()
    if not path.is_dir():
        pytest.skip(f"shared data not found at {path} (set AMR_SHARED_DATA)")
    return path
