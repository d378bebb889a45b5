"""Feeding the mapper without blocking the event loop.

The cheap pose sources (``odometry``, ``fused``) take microseconds per input, so the runtime
calls the mapper inline. Scan matching can take tens of milliseconds on a keyframe with a loop
search (hundreds under load), which would stall the safety tick, the PLC poll and every
websocket if it ran on the event loop. In that mode every pose-source input (encoders,
compass, the pose estimate of each scan) goes, in arrival order, to one worker thread; the
estimate comes back to the loop, which integrates the scan into the grid there. The grid is
therefore only ever written on the loop, where every reader (map stream, downloads, autosave)
lives.

If estimates fall behind (more than ``max_pending_scans`` scans waiting), new scans are
dropped and counted rather than queued without bound; odometry and compass are never dropped.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import TypeVar

from mapping.mapper import Mapper, MapUpdate
from mapping.pose import Covariance
from mapping.types import Beams, CompassSample, EncoderSample, Pose2D

log = logging.getLogger("amr.pose_worker")

ScanDone = Callable[[MapUpdate], None]
T = TypeVar("T")


class PoseWorker:
    """Runs a mapper's pose-source inputs inline or on one ordered worker thread.

    Args:
        mapper: the live mapper.
        threaded: use the worker thread (for scan matching).
        max_pending_scans: scans allowed to wait for an estimate before new ones are dropped.
    """

    def __init__(self, mapper: Mapper, *, threaded: bool, max_pending_scans: int = 3) -> None:
        self.mapper = mapper
        self.threaded = threaded
        self.max_pending_scans = max_pending_scans
        self.pending_scans = 0
        self.dropped_scans = 0
        self.errors = 0
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="pose") if threaded else None
        self._loop: asyncio.AbstractEventLoop | None = None
        # After close() (server shutdown) the drivers may still deliver a last reading: it is
        # dropped, not an error.
        self.closed = False

    def encoders(self, sample: EncoderSample) -> None:
        """Feed encoder counts (in arrival order)."""
        if self.closed:
            return
        if self._executor is None:
            self.mapper.on_encoders(sample)
        else:
            self._submit(self.mapper.on_encoders, sample)

    def compass(self, sample: CompassSample) -> None:
        """Feed a compass reading (in arrival order)."""
        if self.closed:
            return
        if self._executor is None:
            self.mapper.on_compass(sample)
        else:
            self._submit(self.mapper.on_compass, sample)

    def set_pose(self, pose: Pose2D) -> None:
        """Re-anchor the pose source at ``pose`` (``PoseSource.set_pose``), ordered after the
        inputs already queued, so later motion is added to it."""
        if self.closed:
            return
        if self._executor is None:
            self.mapper.pose_source.set_pose(pose)
        else:
            self._submit(self.mapper.pose_source.set_pose, pose)

    def scan(self, beams: Beams, done: ScanDone) -> bool:
        """Estimate the pose of ``beams`` and integrate them; ``done(update)`` runs on the loop.

        Inline, ``done`` runs before this returns. Returns False when the scan was dropped
        because estimates are behind. Raises ValueError (inline) for beams the grid refuses.
        """
        if self.closed:
            return False
        if self._executor is None:
            done(self.mapper.on_scan(beams))
            return True
        if self.pending_scans >= self.max_pending_scans:
            self.dropped_scans += 1
            return False
        loop = self._loop or asyncio.get_running_loop()
        self._loop = loop
        self.pending_scans += 1
        future = self._executor.submit(self.mapper.estimate, beams)

        def finish(fut: Future[tuple[Pose2D, Covariance | None]]) -> None:
            self.pending_scans -= 1
            if self.closed or fut.cancelled():
                return
            try:
                pose, covariance = fut.result()
                update = self.mapper.integrate(beams, pose, covariance)
            except Exception as exc:  # a bad scan must not stop the mapper
                self.errors += 1
                log.warning("scan not integrated: %s", exc)
                return
            done(update)

        def hand_back(fut: Future[tuple[Pose2D, Covariance | None]]) -> None:
            if not loop.is_closed():
                loop.call_soon_threadsafe(finish, fut)

        future.add_done_callback(hand_back)
        return True

    async def run(self, fn: Callable[[], T]) -> T:
        """``fn()`` on the pose thread, after the inputs already queued (a consistent view of
        the pose source, e.g. for the autosave); inline when not threaded. After
        :meth:`close` it waits for the thread to finish and runs ``fn`` on the loop."""
        if self._executor is None:
            return fn()
        if self.closed:
            await asyncio.to_thread(self._executor.shutdown, True)
            return fn()
        return await asyncio.wrap_future(self._executor.submit(fn))

    def close(self) -> None:
        """Stop the worker thread (pending inputs are discarded, later ones dropped)."""
        self.closed = True
        if self._executor is not None:
            self._executor.shutdown(wait=False, cancel_futures=True)

    def _submit(self, fn: Callable[[T], None], sample: T) -> None:
        assert self._executor is not None
        future = self._executor.submit(fn, sample)
        future.add_done_callback(self._log_failure)

    def _log_failure(self, future: Future[None]) -> None:
        if not future.cancelled() and future.exception() is not None:
            self.errors += 1
            log.warning("pose input refused: %s", future.exception())
