"""The shared core of the emulator hosts: the emulator Protocols and the poll loop.

See :mod:`drivers.io.emulator_host` for the hosts themselves.
"""

from __future__ import annotations

import abc
import asyncio
import contextlib
from collections.abc import Callable
from types import TracebackType
from typing import Protocol, runtime_checkable

#: Longest wait between two ``poll`` calls when the emulator gives no deadline.
DEFAULT_TICK_S = 0.005
#: Default cap on bytes queued for a client that does not read.
DEFAULT_MAX_PENDING = 1 << 20


class EmulatorProtocol(Protocol):
    """A sans-I/O device emulator."""

    def receive(self, data: bytes) -> bytes:
        """Feed bytes the client sent; return the bytes the device answers (maybe b"")."""
        ...

    def poll(self, now_ns: int) -> bytes:
        """Return bytes the device sends on its own at ``now_ns`` (b"" when nothing is due)."""
        ...


@runtime_checkable
class HasDeadline(Protocol):
    """Optional: emulators that know when ``poll`` next has something to send."""

    def next_deadline_ns(self) -> int | None:
        """Clock time of the next spontaneous output, or None when idle."""
        ...


@runtime_checkable
class Resettable(Protocol):
    """Optional: emulators that model a power cycle on ``restore()``."""

    def reset(self) -> None:
        """Return to the power-up state."""
        ...


class HostBase(abc.ABC):
    """The poll loop shared by both hosts."""

    def __init__(self, emulator: EmulatorProtocol, clock: Callable[[], int], tick_s: float) -> None:
        self.emulator = emulator
        self._clock = clock
        self._tick_s = tick_s
        self._waiter: asyncio.Future[None] | None = None
        self._task: asyncio.Task[None] | None = None
        self.dropped_bytes = 0

    async def _stop_run_task(self) -> None:
        """Cancel the serving task started by ``__aenter__`` (if any) and wait for it."""
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None

    @abc.abstractmethod
    async def close(self) -> None:
        """Stop serving and release the pty or socket."""

    async def __aexit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        await self.close()

    def _timeout_s(self) -> float:
        if isinstance(self.emulator, HasDeadline):
            deadline = self.emulator.next_deadline_ns()
            if deadline is not None:
                return max(0.0, min(self._tick_s, (deadline - self._clock()) / 1e9))
        return self._tick_s

    @abc.abstractmethod
    def _broadcast(self, data: bytes) -> None:
        """Send spontaneous output to whoever is connected."""

    def _wake(self) -> None:
        waiter = self._waiter
        if waiter is not None and not waiter.done():
            waiter.set_result(None)

    async def run(self) -> None:
        """Serve until cancelled: call ``poll`` on time and send its output."""
        loop = asyncio.get_running_loop()
        while True:
            # A bare future + call_later rather than wait_for(Event.wait()): cheaper per tick,
            # and cancelling it never waits on an inner task.
            self._waiter = loop.create_future()
            timer = loop.call_later(self._timeout_s(), self._wake)
            try:
                await self._waiter
            finally:
                timer.cancel()
                self._waiter = None
            out = self.emulator.poll(self._clock())
            if out:
                self._broadcast(out)

    def _reset_emulator(self) -> None:
        if isinstance(self.emulator, Resettable):
            self.emulator.reset()
