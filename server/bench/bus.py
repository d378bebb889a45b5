"""Benchmarks for the compass codecs and the PLC link (a section of ``amr-console bench``).

* ``compass_decode_frames_per_s``: frames decoded per second by ``CompassDecoder`` for each
  format (median of 5 runs over a buffer of 1000 frames).
* ``plc_telemetry_hz``: telemetry messages per second delivered by ``PlcDriver`` polling at
  20 Hz against the emulator over a pty (driver, relay and pymodbus server in this process).
* ``plc_cpu_percent``: CPU time of this whole process over that run, % of one core.
"""

from __future__ import annotations

import asyncio
import statistics
import time
from typing import Any

from drivers.compass.decoder import CompassDecoder
from drivers.compass.emulator import CompassEmulator, FixedAttitude
from drivers.compass.types import COMPASS_FORMATS
from drivers.plc.driver import PlcDriver, PlcListener
from drivers.plc.emulator import PlcEmulator
from drivers.plc.messages import PlcTelemetry
from drivers.plc.registers import PlcRegisterMap
from server.bench.inputs import with_inputs

#: Compass frames per decode run.
FRAMES = 1000


def _decode_rate(fmt: str, frames: int = 1000) -> float:
    emulator = CompassEmulator(FixedAttitude(0.3, 0.1, -0.05), fmt)  # type: ignore[arg-type]
    data = emulator.frame(0) * frames
    rates = []
    for _ in range(5):
        decoder = CompassDecoder(fmt)  # type: ignore[arg-type]
        start = time.perf_counter()
        n = len(decoder.feed(data))
        rates.append(n / (time.perf_counter() - start))
    return statistics.median(rates)


class _Count(PlcListener):
    def __init__(self) -> None:
        self.n = 0

    def on_telemetry(self, telemetry: PlcTelemetry) -> None:
        self.n += 1


async def _plc(seconds: float, poll_hz: float) -> tuple[float, float]:
    rmap = PlcRegisterMap()
    count = _Count()
    async with PlcEmulator(rmap) as emulator, PlcDriver(emulator.url, rmap, count, poll_hz=poll_hz) as driver:
        driver.set_enabled(True)
        driver.set_heartbeat(True)
        await asyncio.sleep(0.3)
        n0, cpu0, t0 = count.n, time.process_time(), time.monotonic()
        await asyncio.sleep(seconds)
        elapsed = time.monotonic() - t0
        return (count.n - n0) / elapsed, 100.0 * (time.process_time() - cpu0) / elapsed


def run(quick: bool) -> dict[str, Any]:
    """Measure; ``quick`` shortens the PLC run from 10 s to 2 s."""
    seconds = 2.0 if quick else 10.0
    rate_hz, cpu = asyncio.run(_plc(seconds, 20.0))
    figures = {
        "compass_decode_frames_per_s": {fmt: round(_decode_rate(fmt, FRAMES)) for fmt in COMPASS_FORMATS},
        "plc_telemetry_hz": round(rate_hz, 2),
        "plc_cpu_percent": round(cpu, 1),
    }
    plc = f"PlcEmulator (default register map) over a pty, PlcDriver polling at 20 Hz for {seconds:g} s"
    return with_inputs(
        "bus",
        figures,
        {
            "compass_decode_frames_per_s": f"{FRAMES} frames per format from CompassEmulator(FixedAttitude"
            "(0.3, 0.1, -0.05 rad)), median of 5 runs",
            "plc_*": plc,
        },
    )
