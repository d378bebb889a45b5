"""Suite-wide fixtures."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.util import shared_data_dir


@pytest.fixture
def shared_data() -> Path:
    """The shared real-log folder; skips the test when it is absent."""
    path = shared_data_dir()
    if not path.is_dir():
        pytest.skip(f"shared data not found at {path} (set AMR_SHARED_DATA)")
    return path
