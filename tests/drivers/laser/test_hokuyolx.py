"""An independent SCIP client (hokuyolx, PyPI) reads our emulator over loopback TCP.

hokuyolx is written for the UST series; against a URG-04LX it needs ``tsync=False`` and
``convert_time=False`` (protocols.md section 2) and ``get_dist()``. It uses blocking sockets,
so it runs in a worker thread while the emulator host runs on the event loop.
"""

from __future__ import annotations

import asyncio
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest

from drivers.io.emulator_host import TcpHost
from drivers.laser.emulator import LaserEmulator, cluster_values
from drivers.laser.scenes import STEPS

hokuyolx = pytest.importorskip("hokuyolx")


class Recording:
    def __init__(self) -> None:
        self.history: list[tuple[int, npt.NDArray[np.uint32]]] = []
        self.rng = np.random.default_rng(11)
        self.emulator: LaserEmulator | None = None

    def ranges_mm(self, now_ns: int) -> npt.NDArray[np.uint32]:
        r = self.rng.integers(20, 5600, STEPS).astype(np.uint32)
        r[::37] = 0  # error codes pass through untouched
        assert self.emulator is not None
        self.history.append((self.emulator.timer_ms(now_ns), r))
        return r


def client_session(port: int) -> dict[str, Any]:
    laser = hokuyolx.HokuyoLX(addr=("127.0.0.1", port), tsync=False, convert_time=False, timeout=5)
    try:
        out: dict[str, Any] = {"version": laser.version(), "state": laser.sensor_state()}
        out["scans"] = [laser.get_dist() for _ in range(3)]
        out["grouped"] = laser.get_dist(grouping=3)
        out["window"] = laser.get_dist(start=100, end=200, grouping=2)
        out["amin"], out["amax"], out["aforw"] = laser.amin, laser.amax, laser.aforw
    finally:
        laser.close()
    return out


async def test_hokuyolx_reads_exactly_what_the_emulator_sent() -> None:
    source = Recording()
    emu = LaserEmulator(source, timer_start_ms=123_456)
    source.emulator = emu
    async with TcpHost(emu) as host:
        async with asyncio.timeout(30):
            got = await asyncio.to_thread(client_session, host.port)
    assert got["version"]["PROD"] == "SOKUIKI Sensor URG-04LX"
    assert got["version"]["PROT"] == "SCIP 2.0"
    assert got["state"]["LASR"] == "ON"  # hokuyolx switched it on with BM
    assert (got["amin"], got["amax"], got["aforw"]) == (44, 725, 384)
    assert len(source.history) == 5
    for (stamp, scan), (sent_ms, sent) in zip(got["scans"], source.history[:3], strict=True):
        assert stamp == sent_ms
        assert scan.dtype == np.uint32 and scan.size == 682
        assert np.array_equal(scan, sent[44:726])
    stamp, grouped = got["grouped"]
    assert stamp == source.history[3][0]
    assert grouped.size == 228
    assert np.array_equal(grouped, cluster_values(source.history[3][1], 44, 725, 3))
    _, window = got["window"]
    assert np.array_equal(window, cluster_values(source.history[4][1], 100, 200, 2))
    assert window.size == 51
