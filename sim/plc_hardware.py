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

:class:`PlcProcess` is the same in a child process (``python -m sim.plc_hardware``), so the
emulator does not even share the interpreter lock with the server it is measured against;
it reports each change of the enable register on its stdout with a ``time.monotonic_ns``
stamp (the same clock in every process on Linux).
"""

from __future__ import annotations

import asyncio
import contextlib
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from types import TracebackType

from drivers.plc.emulator import PlcEmulator
from drivers.plc.registers import PlcRegisterMap

#: How long start and stop wait for the emulator's thread (s).
THREAD_WAIT_S = 10.0


class PlcOnThread:
    """A ``PlcEmulator`` on its own thread (see the module docstring). Context manager."""

    def __init__(
        self,
        register_map: PlcRegisterMap | None = None,
        on_change: Callable[[bool, int], None] | None = None,
    ) -> None:
        self.emulator = PlcEmulator(register_map if register_map is not None else PlcRegisterMap())
        #: called on the emulator's thread with (enabled, stamp_ns) on every change
        self.on_change = on_change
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
        else:
            return
        if self.on_change is not None:
            self.on_change(enabled, now)


class PlcProcess:
    """:class:`PlcOnThread` in a child process, with the same ``url``, ``enabled``,
    ``disabled``, ``enabled_at_ns`` and ``disabled_at_ns``. Context manager."""

    def __init__(self) -> None:
        self.disabled = threading.Event()
        self.enabled = threading.Event()
        self.disabled_at_ns = 0
        self.enabled_at_ns = 0
        self.url = ""
        self._proc: subprocess.Popen[str] | None = None
        self._reader: threading.Thread | None = None

    def __enter__(self) -> PlcProcess:
        proc = subprocess.Popen(
            [sys.executable, "-m", "sim.plc_hardware"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        self._proc = proc
        assert proc.stdout is not None
        line = proc.stdout.readline().split()
        if len(line) != 2 or line[0] != "url":
            self.__exit__(None, None, None)
            raise RuntimeError(f"the PLC process did not start: {line!r}")
        self.url = line[1]
        self._reader = threading.Thread(target=self._read, name="plc-process", daemon=True)
        self._reader.start()
        return self

    def _read(self) -> None:
        assert self._proc is not None and self._proc.stdout is not None
        for line in self._proc.stdout:
            what, _, stamp = line.partition(" ")
            if what == "enabled":
                self.enabled_at_ns = int(stamp)
                self.disabled.clear()
                self.enabled.set()
            elif what == "disabled":
                self.disabled_at_ns = int(stamp)
                self.enabled.clear()
                self.disabled.set()

    def __exit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        proc = self._proc
        if proc is None:
            return
        if proc.stdin is not None:
            with contextlib.suppress(OSError):
                proc.stdin.close()  # the child stops when its stdin closes
        try:
            proc.wait(THREAD_WAIT_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(THREAD_WAIT_S)
        if self._reader is not None:
            self._reader.join(THREAD_WAIT_S)
        if proc.stdout is not None:
            proc.stdout.close()
        self._proc = None


def _child() -> None:
    """``python -m sim.plc_hardware``: print ``url URL``, then ``enabled|disabled NS`` on every
    change of the enable register; stop when stdin closes."""

    def report(enabled: bool, stamp_ns: int) -> None:
        print("enabled" if enabled else "disabled", stamp_ns, flush=True)

    with PlcOnThread(on_change=report) as plc:
        print("url", plc.url, flush=True)
        sys.stdin.read()  # until the parent closes it


if __name__ == "__main__":
    _child()
