"""Re-composing the live map off the event loop after each pose-graph optimisation.

The mapper integrates scans on the event loop (``server.control.pose_worker``). After a
loop closure it reports ``recompose_due``; :meth:`Recomposer.poke` (called after every
integrated scan) then plans the composition on the loop (cheap: which submaps moved, a
snapshot of the active one), runs the resampling on its own worker thread, and back on
the loop swaps the region in (``Mapper.finish_recompose``, which also re-applies the scans
integrated meanwhile) and hands the changed tiles to ``on_tiles``: the runtime streams
them as an ordinary delta with a new map version, so ``Resume(version)`` keeps working and
the revision layer, composited at stream time in world coordinates, stays on top as it is.

One composition runs at a time; closures during it are folded into the next one.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor

from mapping import compose
from mapping.mapper import Mapper

log = logging.getLogger("amr.recompose")

TileKey = tuple[int, int]


class Recomposer:
    """Runs the mapper's re-compositions on a worker thread (see the module docstring).

    Args:
        mapper: the live mapper (written on the loop only).
        on_tiles: called on the loop with the tiles a swapped-in composition changed.
    """

    def __init__(self, mapper: Mapper, on_tiles: Callable[[set[TileKey]], None]) -> None:
        self.mapper = mapper
        self.on_tiles = on_tiles
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="recompose")
        self._running = False
        self._idle: asyncio.Event | None = None
        self.closed = False
        self.compositions = 0
        self.discarded = 0
        self.errors = 0
        #: seconds the worker spent on the last composition, and tiles it changed
        self.last_run_s = 0.0
        self.last_tiles = 0

    @property
    def running(self) -> bool:
        return self._running

    def poke(self) -> bool:
        """Start a composition if one is due and none runs; True if one was started."""
        if self.closed or self._running or not self.mapper.recompose_due:
            return False
        job = self.mapper.begin_recompose()
        if job is None:
            return False
        loop = asyncio.get_running_loop()
        self._running = True
        if self._idle is None:
            self._idle = asyncio.Event()
        self._idle.clear()
        grid = self.mapper.grid

        def work() -> tuple[compose.ComposeResult, float]:
            t0 = time.perf_counter()
            result = compose.run(job, grid)
            return result, time.perf_counter() - t0

        future = self._executor.submit(work)

        def hand_back(fut: Future[tuple[compose.ComposeResult, float]]) -> None:
            if not loop.is_closed():
                loop.call_soon_threadsafe(self._finish, fut)

        future.add_done_callback(hand_back)
        return True

    async def wait_idle(self) -> None:
        """Return once no composition is running (swapped in or discarded)."""
        while self._running and self._idle is not None:
            await self._idle.wait()

    def _finish(self, fut: Future[tuple[compose.ComposeResult, float]]) -> None:
        self._running = False
        if self._idle is not None:
            self._idle.set()
        if self.closed or fut.cancelled():
            return
        try:
            result, run_s = fut.result()
            tiles = self.mapper.finish_recompose(result)
        except Exception:  # a failed composition must not stop the mapper
            self.errors += 1
            log.exception("re-composition failed")
            return
        self.last_run_s = run_s
        if tiles is None:
            self.discarded += 1  # the map changed under it; the submaps stay due
        else:
            self.compositions += 1
            self.last_tiles = len(tiles)
            if tiles:
                self.on_tiles(tiles)
        self.poke()

    def close(self) -> None:
        """Stop the worker (a running composition is dropped)."""
        self.closed = True
        self._executor.shutdown(wait=False, cancel_futures=True)
