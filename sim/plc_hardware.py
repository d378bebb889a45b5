"""The PLC emulator as a separate piece of hardware: its own thread and asyncio loop.

``serve --sim`` runs the PLC emulator on the server's main loop (``sim.embedded``), so its
answers wait for whatever that loop is doing. Real PLCs do not. :class:`PlcOnThread` runs
``drivers.plc.emulator.PlcEmulator`` (the real pymodbus RTU server, on loopback TCP) on a
thread of its own, so a test or a benchmark can see when a write reaches the PLC's
registers without the server's main loop having any part in it.

Usage::

    with PlcOnThread() as plc:          # plc.url: socket://127.0.0.1:PORT for the PLC driver
        plc.disabled.wait(0.5)          # set once the holding registers show enable = 0
        plc.disabled_at_ns              # when that was seen (time.monotonic_ns)

The registers are read back after every reply the emulator sends (a reply means the
request before it has been applied), so ``disabled``/``enabled`` follow the PLC driver's
writes within one bus transaction, without polling.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
import time
from types import TracebackType

from drivers.plc.emulator import PlcEmulator
from drivers.plc.registers import PlcRegisterMap

#: How long start and stop wait for the emulator's thread (s).
THREAD_WAIT_S = 10.0


class PlcOnThread:
    """A ``PlcEmulator`` on its own thread (see the module docstring). Context manager."""

    def __init__(self, register_map: PlcRegisterMap | None = None) -> None:
        self.emulator = PlcEmulator(register_map if register_map is not None else PlcRegisterMap())
        #: set while the holding registers show the drive disabled / enabled
        self.disabled = threading.Event()
        self.enabled = threading.Event()
        #: when the registers last changed to disabled / enabled (monotonic ns)
        self.disabled_at_ns = 0
        self.enabled_at_ns = 0
        self.url = ""
        self._checks: set[asyncio.Task[None]] = set()
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._loop.run_forever, name="plc-hardware", daemon=True)

    def __enter__(self) -> PlcOnThread:
        self._thread.start()
        self.url = asyncio.run_coroutine_threadsafe(self._start(), self._loop).result(THREAD_WAIT_S)
        return self

    def __exit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        with contextlib.suppress(Exception):
            asyncio.run_coroutine_threadsafe(self.emulator.close(), self._loop).result(THREAD_WAIT_S)
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(THREAD_WAIT_S)
        if not self._thread.is_alive():
            self._loop.close()

    async def _start(self) -> str:
        url = await self.emulator.start(pty=False, listen="socket://127.0.0.1:0")
        loop = asyncio.get_running_loop()

        def tap(direction: str, data: bytes) -> bytes | None:
            if direction == "from_device":
                task = loop.create_task(self._check())
                self._checks.add(task)
                task.add_done_callback(self._checks.discard)
            return None

        self.emulator.set_tap(tap)
        return url

    async def _check(self) -> None:
        try:
            enabled = (await self.emulator.read_holding_commands()).enabled
        except ValueError:  # a junk register value: nothing to report
            return
        now = time.monotonic_ns()
        if enabled and not self.enabled.is_set():
            self.enabled_at_ns = now
            self.disabled.clear()
            self.enabled.set()
        elif not enabled and not self.disabled.is_set():
            self.disabled_at_ns = now
            self.enabled.clear()
            self.disabled.set()
