"""Test helpers shared across the suite."""

from __future__ import annotations

import os
import socket
from pathlib import Path

#: One "millisecond" for test timeouts; scale with AMR_TEST_MS_SCALE on slow machines.
MS = 0.001 * float(os.environ.get("AMR_TEST_MS_SCALE", "1"))

REPO_ROOT = Path(__file__).resolve().parent.parent
FIXTURES = REPO_ROOT / "tests" / "fixtures"


def shared_data_dir() -> Path:
    """Where the real logs live: $AMR_SHARED_DATA, default ../shared/data from the repo root."""
    return Path(os.environ.get("AMR_SHARED_DATA", str(REPO_ROOT.parent / "shared" / "data")))


def free_port() -> int:
    """Return a TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
