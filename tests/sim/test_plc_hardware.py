"""``sim/plc_hardware.py``: the PLC emulator on its own thread reports the enable register as
the real PLC driver writes it, without polling and without the caller's loop."""

from __future__ import annotations

import asyncio
import threading
import time

from drivers.plc.driver import PlcDriver, PlcListener
from drivers.plc.registers import PlcRegisterMap
from sim.plc_hardware import PlcOnThread, PlcProcess
from tests.util import MS


async def test_enable_register_changes_are_seen_on_the_emulator_thread() -> None:
    with PlcOnThread() as plc:
        assert plc.url.startswith("socket://127.0.0.1:")
        driver = PlcDriver(plc.url, PlcRegisterMap(), PlcListener(), poll_hz=20.0)
        async with driver:
            driver.set_enabled(True)
            assert await asyncio.to_thread(plc.enabled.wait, 5000 * MS)
            assert not plc.disabled.is_set()
            t0 = time.monotonic_ns()
            driver.set_enabled(False)
            assert await asyncio.to_thread(plc.disabled.wait, 5000 * MS)
            assert not plc.enabled.is_set() and plc.disabled_at_ns > t0
            driver.set_enabled(True)
            assert await asyncio.to_thread(plc.enabled.wait, 5000 * MS)
            assert plc.enabled_at_ns > plc.disabled_at_ns
    assert not any(t.name == "plc-hardware" for t in threading.enumerate())  # stopped on exit


async def test_the_child_process_reports_the_same_changes_with_comparable_stamps() -> None:
    with PlcProcess() as plc:
        assert plc.url.startswith("socket://127.0.0.1:")
        driver = PlcDriver(plc.url, PlcRegisterMap(), PlcListener(), poll_hz=20.0)
        async with driver:
            driver.set_enabled(True)
            assert await asyncio.to_thread(plc.enabled.wait, 5000 * MS)
            t0 = time.monotonic_ns()
            driver.set_enabled(False)
            assert await asyncio.to_thread(plc.disabled.wait, 5000 * MS)
            # The child's monotonic clock is this process's: the stamp falls after the write.
            assert t0 < plc.disabled_at_ns <= time.monotonic_ns() and not plc.enabled.is_set()
