"""``amr-console bench`` section ``laser``: decode throughput and the driver over a pty.

* ``laser_decode_replies_per_s``: full 682-step GD replies (3-char, 2134 bytes) through
  :class:`~drivers.laser.codec.ScipParser` per CPU second, median of several batches;
  ``laser_decode_md_replies_per_s`` the same for MD data replies; ``*_per_wall_s`` the
  same per wall-clock second (lower on a loaded machine).
* ``laser_pty_*``: the emulator runs in a child process (``amr-console emulate laser
  --pty``) streaming MD at 10 Hz; the driver runs here, so this process's CPU time is the
  driver's. 60 s, or ~3 s when ``quick``. Lost scans are counted from the device timer.
"""

from __future__ import annotations

import asyncio
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from drivers.laser.codec import ScipParser, encode_scan
from drivers.laser.driver import LaserDriver, LaserListener
from drivers.laser.messages import LaserScanMsg
from server.bench.inputs import with_inputs

_REPO = Path(__file__).resolve().parent.parent.parent


def _decode_rates(reply: bytes, batch: int, repeats: int) -> tuple[float, float]:
    """(replies per CPU second, replies per wall second), medians over ``repeats`` batches.

    The CPU figure (``time.process_time``) is the decoder's own cost; on a shared machine
    the wall-clock figure also counts time the scheduler gave to other processes.
    """
    parser = ScipParser()
    if len(parser.feed(reply)) != 1:
        raise RuntimeError("benchmark reply does not decode")
    cpu_rates, wall_rates = [], []
    for _ in range(repeats):
        cpu0, wall0 = time.process_time(), time.perf_counter()
        for _ in range(batch):
            parser.feed(reply)
        cpu1, wall1 = time.process_time(), time.perf_counter()
        cpu_rates.append(batch / max(cpu1 - cpu0, 1e-9))
        wall_rates.append(batch / (wall1 - wall0))
    return statistics.median(cpu_rates), statistics.median(wall_rates)


class _Counter(LaserListener):
    def __init__(self) -> None:
        self.stamps_ms: list[int] = []
        self.first = asyncio.Event()

    def on_scan(self, scan: LaserScanMsg) -> None:
        self.stamps_ms.append(scan.device_stamp_ms)
        self.first.set()


async def _drive(path: str, duration_s: float) -> dict[str, Any]:
    counter = _Counter()
    driver = LaserDriver(path, counter, mode="MD")
    await driver.start()
    try:
        async with asyncio.timeout(10):
            await counter.first.wait()
        first = len(counter.stamps_ms)
        cpu0, wall0 = time.process_time(), time.perf_counter()
        await asyncio.sleep(duration_s)
        cpu1, wall1 = time.process_time(), time.perf_counter()
        stamps = counter.stamps_ms[first - 1 :]
    finally:
        await driver.stop()
    span_ms = (stamps[-1] - stamps[0]) % (1 << 24)
    expected = round(span_ms / 100) + 1
    return {
        "laser_pty_cpu_percent": round(100.0 * (cpu1 - cpu0) / (wall1 - wall0), 2),
        "laser_pty_scans": len(stamps),
        "laser_pty_scans_lost": max(expected - len(stamps), 0),
        "laser_pty_gaps_seen_by_driver": driver.gaps,
        "laser_pty_checksum_errors": driver.parser.checksum_errors,
        "laser_pty_seconds": round(wall1 - wall0, 1),
    }


def _pty_run(duration_s: float) -> dict[str, Any]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "server", "emulate", "laser", "--pty"],
        cwd=_REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        if not line.startswith("listening on "):
            raise RuntimeError(f"laser emulator did not start: {line!r}")
        return asyncio.run(_drive(line.removeprefix("listening on ").strip(), duration_s))
    finally:
        proc.terminate()
        proc.wait(timeout=10)
        if proc.stdout is not None:
            proc.stdout.close()


def run(quick: bool) -> dict[str, Any]:
    """Measure and return the laser figures (medians; see the module docstring)."""
    rng = np.random.default_rng(0)
    values = rng.integers(20, 5600, 682).astype(np.uint32)
    gd = encode_scan(b"GD0044072500", "00", 123_456, values, 3)
    md = encode_scan(b"MD0044072500000", "99", 123_456, values, 3)
    batch, repeats = (500, 5) if quick else (5000, 9)
    gd_cpu, gd_wall = _decode_rates(gd, batch, repeats)
    md_cpu, md_wall = _decode_rates(md, batch, repeats)
    out: dict[str, Any] = {
        "laser_decode_replies_per_s": round(gd_cpu),
        "laser_decode_md_replies_per_s": round(md_cpu),
        "laser_decode_replies_per_wall_s": round(gd_wall),
        "laser_decode_md_replies_per_wall_s": round(md_wall),
    }
    seconds = 3.0 if quick else 60.0
    out.update(_pty_run(seconds))
    out["laser_bench_load_average_1min"] = round(os.getloadavg()[0], 2)
    return with_inputs(
        "laser",
        out,
        {
            "laser_decode_*": f"one 682-step GD and one MD reply (3-char encoding) of seeded random ranges "
            f"(numpy default_rng(0), 20..5600 mm), {repeats} batches of {batch}",
            "laser_pty_*": f"amr-console emulate laser --pty (box scene) streaming MD at 10 Hz, "
            f"read by LaserDriver for {seconds:g} s",
            "laser_bench_load_average_1min": "os.getloadavg() after the runs",
        },
    )
