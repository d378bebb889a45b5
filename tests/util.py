"""Test helpers shared across the suite."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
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


@contextmanager
def emulator_process(device: str, *args: str) -> Iterator[tuple[str, subprocess.Popen[str]]]:
    """Run ``amr-console emulate DEVICE ARGS`` in a child process; yield (where it listens,
    the process) once it has announced ``listening on ...``; stop it on exit."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "server", "emulate", device, *args],
        cwd=REPO_ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()  # blocks until the emulator is listening (or exits)
        assert line.startswith("listening on "), (line, proc.stderr.read() if proc.stderr else "")
        yield line.removeprefix("listening on ").strip(), proc
    finally:
        if proc.poll() is None:
            proc.terminate()
        proc.wait(timeout=10_000 * MS)
        for stream in (proc.stdout, proc.stderr):
            if stream is not None:
                stream.close()
