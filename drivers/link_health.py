"""Bookkeeping behind a driver's ``DeviceState``: link state, error counters, message rate."""

from __future__ import annotations

import abc
import asyncio
import contextlib
from collections import deque
from collections.abc import Callable
from types import TracebackType
from typing import Self

from drivers.state import DeviceState, LinkState, StateListener

#: Message rate is measured over this trailing window.
RATE_WINDOW_NS = 2_000_000_000
#: While running, a state snapshot goes out at least this often.
PUBLISH_PERIOD_NS = 1_000_000_000


class LinkHealth:
    """Tracks one link and publishes ``DeviceState`` on change and about once per second.

    Counters are cumulative across reconnects: drivers add their parsers' counts through
    :meth:`set_counters` with a running base.
    """

    def __init__(self, name: str, listener: StateListener, clock: Callable[[], int]) -> None:
        self.name = name
        self.listener = listener
        self.clock = clock
        self.link = LinkState.CONNECTING
        self.last_error: str | None = None
        self.checksum_errors = 0
        self.resyncs = 0
        self.reconnects = 0
        self._stamps: deque[int] = deque()
        self._last_publish_ns: int | None = None
        self._was_connected = False

    def message(self, now_ns: int) -> None:
        """Record one decoded message."""
        self._stamps.append(now_ns)
        self._trim(now_ns)

    def _trim(self, now_ns: int) -> None:
        while self._stamps and now_ns - self._stamps[0] > RATE_WINDOW_NS:
            self._stamps.popleft()

    def rate_hz(self, now_ns: int) -> float:
        """Messages per second over the trailing window."""
        self._trim(now_ns)
        if len(self._stamps) < 2:
            return 0.0
        span = self._stamps[-1] - self._stamps[0]
        return (len(self._stamps) - 1) * 1e9 / span if span > 0 else 0.0

    def set_counters(self, checksum_errors: int, resyncs: int) -> None:
        """Update cumulative error counters (publishes if they grew)."""
        changed = checksum_errors != self.checksum_errors or resyncs != self.resyncs
        self.checksum_errors, self.resyncs = checksum_errors, resyncs
        if changed:
            self.publish()

    def set_link(self, link: LinkState, error: str | None = None) -> None:
        """Change the link state (and the last error when given); publishes on change."""
        changed = link != self.link or (error is not None and error != self.last_error)
        if link == LinkState.CONNECTED and self.link != LinkState.CONNECTED:
            if self._was_connected:
                self.reconnects += 1
            self._was_connected = True
        self.link = link
        if error is not None:
            self.last_error = error
        if changed:
            self.publish()

    def snapshot(self) -> DeviceState:
        """The current state."""
        now = self.clock()
        return DeviceState(
            name=self.name,
            link=self.link,
            last_error=self.last_error,
            message_rate_hz=self.rate_hz(now),
            checksum_errors=self.checksum_errors,
            resyncs=self.resyncs,
            reconnects=self.reconnects,
            stamp_ns=now,
        )

    def publish(self) -> None:
        """Send a snapshot to the listener."""
        state = self.snapshot()
        self._last_publish_ns = state.stamp_ns
        self.listener.on_state(state)

    def tick(self) -> None:
        """Publish if the last snapshot is older than a second."""
        now = self.clock()
        if self._last_publish_ns is None or now - self._last_publish_ns >= PUBLISH_PERIOD_NS:
            self.publish()


async def stop_task(task: asyncio.Task[None]) -> None:
    """Cancel ``task`` and wait for it to end.

    Python 3.11's ``asyncio.wait_for`` can swallow a cancellation that races with its inner
    future completing (CPython gh-86296), and pymodbus waits that way on every request; so
    the cancellation is repeated until the task is really done.
    """
    while not task.done():
        task.cancel()
        await asyncio.wait({task}, timeout=0.05)
    with contextlib.suppress(asyncio.CancelledError):
        await task


class BackgroundDriver(abc.ABC):
    """The lifecycle shared by the polling/streaming drivers: a background ``run()`` task.

    Subclasses set ``health`` (a :class:`LinkHealth`), ``url`` and ``_task = None`` in their
    constructor, and implement ``run()`` (returns only when cancelled) and ``_release()``
    (close the port). Use ``async with driver:`` or ``await start()`` / ``await close()``.
    """

    task_name = "driver"
    health: LinkHealth
    url: str
    _task: asyncio.Task[None] | None

    @abc.abstractmethod
    async def run(self) -> None:
        """Connect, exchange data and reconnect until cancelled."""

    @abc.abstractmethod
    async def _release(self) -> None:
        """Close the port (called after the task has stopped)."""

    async def start(self) -> None:
        """Start the background task (idempotent)."""
        if self._task is None or self._task.done():
            self._task = asyncio.create_task(self.run(), name=f"{self.task_name} {self.url}")

    async def close(self) -> None:
        """Stop the task, release the port and report STOPPED."""
        if self._task is not None:
            await stop_task(self._task)
            self._task = None
        await self._release()
        self.health.set_link(LinkState.STOPPED)

    async def __aenter__(self) -> Self:
        await self.start()
        return self

    async def __aexit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        await self.close()
