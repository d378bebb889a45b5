"""A bounded worker pool for slow work requested by clients (scrypt, map exports).

``workers`` threads, and at most ``max_pending`` jobs queued or running: beyond that
``run`` raises :class:`PoolBusyError` at once (the route answers 503 with ``Retry-After``), so a
flood of requests neither queues without end nor takes the CPU from the control loop. The
jobs must release the GIL for most of their time (scrypt, zlib, numpy and PNG encoding do).
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any, TypeVar

from server.errors import PoolBusyError

__all__ = ["BoundedPool", "PoolBusyError"]

_T = TypeVar("_T")


class BoundedPool:
    """See the module docstring. Owned by the lifespan; ``close()`` at shutdown."""

    def __init__(self, name: str, workers: int = 1, max_pending: int = 4) -> None:
        self.name = name
        self._executor = ThreadPoolExecutor(max_workers=workers, thread_name_prefix=name)
        self._max_pending = max_pending
        self._pending = 0
        self.refused = 0

    @property
    def pending(self) -> int:
        return self._pending

    async def run(self, fn: Callable[..., _T], *args: Any) -> _T:
        """Run ``fn(*args)`` on the pool. Raises ``PoolBusyError`` when the pool is full."""
        if self._pending >= self._max_pending:
            self.refused += 1
            raise PoolBusyError(f"too many {self.name} jobs in progress")
        self._pending += 1
        try:
            return await asyncio.get_running_loop().run_in_executor(self._executor, fn, *args)
        finally:
            self._pending -= 1

    def close(self) -> None:
        self._executor.shutdown(wait=False, cancel_futures=True)
