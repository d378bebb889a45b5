"""The control thread: the safety tick, the e-stop, the watchdog and the PLC writes on their
own thread with their own asyncio event loop.

Why a thread: the main (uvicorn) loop also parses requests, serves websockets, encodes maps
and commits revisions. None of that may delay a watchdog trip or an e-stop, so the
supervisor (``server.control.control_core.ControlCore``) and the PLC driver live on a loop
that runs nothing else. The app's lifespan starts it (:meth:`ControlLoop.start`) before the
devices and stops it (:meth:`ControlLoop.stop`) after them; the PLC driver is entered on it
(:meth:`ControlLoop.enter_context`), so its Modbus client, poll task and writes never touch
the main loop.

Threading contract:

* **In:** :meth:`ControlLoop.submit` is *the* thread-safe command entry point. Any command
  source (the teleop websocket through ``server.control.commands``, the autonomy) hands a
  ``fn(core) -> reason`` over with it; it never waits, and the control thread never waits
  on the caller. ``reply(reason)`` is called later on the main loop. Commands run in the
  order submitted, each followed by a tick and a PLC write.
* **Out:** the core hands events and ``SafetyState`` to the main loop with
  :meth:`ControlLoop.to_main` (``call_soon_threadsafe``); the main loop reads
  ``core.snapshot`` (an immutable :class:`~server.control.control_core.ControlSnapshot`)
  for telemetry and the status API.
* **Not started** (unit tests, and before start/after stop) everything runs inline on the
  caller's thread, in the same order, so the sans-I/O tests drive the same code.

The GIL: the control thread still shares the interpreter with the main loop and the worker
pools. A thread that wants the GIL gets it within the switch interval (``sys.getswitchinterval``,
5 ms by default) while others run Python code, so a 20 ms tick can be late by a few
intervals under load, never by the length of a slow job. ``tick_lateness_ns`` keeps the
recent lateness of every tick (the ``control`` bench reports it).

Other processes: on a busy machine the kernel may keep a woken thread waiting for a CPU for
tens of milliseconds. ``rt_priority`` (``[server] control_rt_priority``, 10 by default)
puts the control thread under ``SCHED_FIFO`` at that priority, so it runs as soon as it is
woken whatever else the machine runs (it needs ``CAP_SYS_NICE``; refused, the thread stays
at normal priority with a warning). Threads it starts get the normal policy back
(``SCHED_RESET_ON_FORK``). It still waits for the GIL like any thread.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import logging
import os
import threading
from collections import deque
from collections.abc import Callable, Coroutine
from typing import Any, TypeVar

from server.control.control_core import ControlCore

log = logging.getLogger("amr.control")

T = TypeVar("T")
#: A command for the control thread: runs with the core, returns a refusal reason or None.
ControlCommand = Callable[[ControlCore], "str | None"]
#: Receives a command's refusal reason (or None) on the main loop.
Reply = Callable[["str | None"], None]

#: How long start and stop wait for the thread.
THREAD_WAIT_S = 5.0


class ControlLoop:
    """The control thread (see the module docstring).

    Args:
        core: the supervisor and PLC output; owned by the control thread once started.
        period_s: the tick period (``1 / control_hz``).
    """

    def __init__(self, core: ControlCore, period_s: float = 0.02, rt_priority: int = 0) -> None:
        self.core = core
        self.period_s = period_s
        #: SCHED_FIFO priority for the control thread (1..99), 0 = the normal policy
        self.rt_priority = rt_priority
        #: whether the running control thread got ``SCHED_FIFO``
        self.realtime = False
        self._loop: asyncio.AbstractEventLoop | None = None
        self._main: asyncio.AbstractEventLoop | None = None
        self._main_ident: int | None = None
        self._thread: threading.Thread | None = None
        self._stopping: asyncio.Event | None = None
        #: lateness of each recent tick against its schedule (ns)
        self.tick_lateness_ns: deque[int] = deque(maxlen=4096)
        self.ticks = 0

    # ------------------------------------------------------------------ lifecycle
    @property
    def running(self) -> bool:
        return self._loop is not None

    @property
    def thread_id(self) -> int | None:
        """The control thread's ``threading.get_ident()`` while it runs."""
        t = self._thread
        return None if t is None else t.ident

    def on_control_thread(self) -> bool:
        t = self._thread
        return t is not None and threading.get_ident() == t.ident

    async def start(self) -> None:
        """Start the thread and its loop (call on the main loop, which receives ``to_main``)."""
        if self._thread is not None:
            raise RuntimeError("the control loop is already running")
        self._main = asyncio.get_running_loop()
        self._main_ident = threading.get_ident()
        ready = threading.Event()
        self._thread = threading.Thread(target=self._thread_main, args=(ready,), name="control", daemon=True)
        self._thread.start()
        if not await asyncio.to_thread(ready.wait, THREAD_WAIT_S):
            raise RuntimeError("the control thread did not start")
        self.core.to_main = self.to_main

    async def stop(self) -> None:
        """Stop the tick and the thread (after the PLC driver was closed on it)."""
        loop, thread, stopping = self._loop, self._thread, self._stopping
        if loop is None or thread is None or stopping is None:
            return
        with contextlib.suppress(RuntimeError):
            loop.call_soon_threadsafe(stopping.set)
        await asyncio.to_thread(thread.join, THREAD_WAIT_S)
        if thread.is_alive():
            log.error("the control thread did not stop within %.0f s", THREAD_WAIT_S)
        self._thread = None
        # From here on the caller's thread is the only one: run inline again.
        self.core.to_main = _inline

    def _thread_main(self, ready: threading.Event) -> None:
        self.realtime = self.rt_priority > 0 and _go_realtime(self.rt_priority)
        loop = asyncio.new_event_loop()
        asyncio.set_event_loop(loop)
        try:
            loop.run_until_complete(self._serve(loop, ready))
            loop.run_until_complete(loop.shutdown_asyncgens())
        finally:
            self._loop = None
            loop.close()

    async def _serve(self, loop: asyncio.AbstractEventLoop, ready: threading.Event) -> None:
        self._stopping = asyncio.Event()
        self._loop = loop
        ticker = asyncio.create_task(self._ticks(), name="control tick")
        ready.set()
        await self._stopping.wait()
        ticker.cancel()
        others = [t for t in asyncio.all_tasks() if t is not asyncio.current_task()]
        for task in others:  # anything left (a driver not closed): cancel it here, on its loop
            task.cancel()
        await asyncio.gather(*others, return_exceptions=True)

    async def _ticks(self) -> None:
        loop = asyncio.get_running_loop()
        period = self.period_s
        next_t = loop.time()
        while True:
            late = loop.time() - next_t
            self.tick_lateness_ns.append(int(late * 1e9))
            self.ticks += 1
            try:
                self.core.actuate()
                self.core.flush()
            except Exception:  # a bug in one tick must not stop the control loop
                log.exception("control tick failed")
            next_t += period
            delay = next_t - loop.time()
            if delay < -period:  # fell behind: do not burst to catch up
                next_t = loop.time()
                delay = 0.0
            await asyncio.sleep(max(0.0, delay))

    # ------------------------------------------------------------------ in
    def submit(self, fn: ControlCommand, reply: Reply | None = None) -> None:
        """Hand a command to the control thread (thread-safe, never waits).

        ``fn(core)`` runs on the control thread in submission order; its PLC output is set
        before the step's events are stored and published; ``reply(reason)`` then runs on
        the main loop. Inline when the control loop is not running.
        """
        loop = self._loop
        if loop is None or self.on_control_thread():
            self._run(fn, reply)
            return
        try:
            loop.call_soon_threadsafe(self._run, fn, reply)
        except RuntimeError:  # closed while we looked: the thread is gone, so run here
            self._run(fn, reply)

    async def call(self, fn: Callable[[ControlCore], T]) -> T:
        """Run ``fn(core)`` on the control thread and await its result (main-loop callers
        that need one: start-up, shutdown, the fault tools). Never used for commands."""
        loop = self._loop
        if loop is None or self.on_control_thread():
            result = fn(self.core)
            self.core.flush()
            return result
        done: concurrent.futures.Future[T] = concurrent.futures.Future()

        def run() -> None:
            try:
                done.set_result(fn(self.core))
            except BaseException as exc:  # handed to the awaiting caller
                done.set_exception(exc)
            self._after_step()

        loop.call_soon_threadsafe(run)
        return await asyncio.wrap_future(done)

    async def run_coro(self, coro: Coroutine[Any, Any, T]) -> T:
        """Await ``coro`` on the control loop (inline when it is not running)."""
        loop = self._loop
        if loop is None:
            return await coro
        return await asyncio.wrap_future(asyncio.run_coroutine_threadsafe(coro, loop))

    async def enter_context(self, stack: contextlib.AsyncExitStack, cm: Any) -> Any:
        """Enter the async context manager ``cm`` (the PLC driver) on the control loop and
        push its exit, also on the control loop, onto ``stack``."""
        entered = await self.run_coro(cm.__aenter__())

        async def leave() -> None:
            await self.run_coro(cm.__aexit__(None, None, None))

        stack.push_async_callback(leave)
        return entered

    def _run(self, fn: ControlCommand, reply: Reply | None) -> None:
        try:
            reason = fn(self.core)
        except Exception as exc:  # a bug in one command: refuse it, keep the control path
            log.exception("control command failed")
            reason = f"internal error: {type(exc).__name__}"
        self._after_step()
        if reply is not None:
            self.to_main(reply, reason)

    def _after_step(self) -> None:
        loop = self._loop
        if loop is None or not self.on_control_thread():
            self.core.flush()
        else:
            # The PLC driver's write task was woken by the command; let it send first, then
            # store the latch and tell the main loop (``ControlCore.flush``).
            loop.call_soon(self.core.flush)

    # ------------------------------------------------------------------ out
    def to_main(self, fn: Callable[..., None], *args: object) -> None:
        """Run ``fn(*args)`` on the main loop (inline when already there or not started)."""
        main = self._main
        if main is None or self._thread is None or threading.get_ident() == self._main_ident:
            fn(*args)
            return
        with contextlib.suppress(RuntimeError):  # the main loop closed: shutting down
            main.call_soon_threadsafe(fn, *args)


def _inline(fn: Callable[..., None], *args: object) -> None:
    fn(*args)


def _go_realtime(priority: int) -> bool:
    """``SCHED_FIFO`` at ``priority`` for the calling thread; threads it starts get the normal
    policy back. False (and a warning) when the system refuses."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(priority))
    except (OSError, AttributeError) as exc:  # no CAP_SYS_NICE, or not Linux
        log.warning("the control thread stays at normal priority (SCHED_FIFO %d refused: %s)", priority, exc)
        return False
    log.info("the control thread runs under SCHED_FIFO at priority %d", priority)
    return True
