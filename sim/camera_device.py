"""A simulated capture device: rendered camera frames as a raw video stream on loopback TCP.

The server's capture source opens it with PyAV exactly as it opens a V4L2 device, only with
``format = "rawvideo"`` and the URL ``tcp://127.0.0.1:<port>`` (``CameraDevice.url``,
``CameraDevice.options``): the frames then take the same path to the browser as a real
camera's. Frames are packed ``rgb24``, ``WIDTH_PX`` x ``HEIGHT_PX``, one after another.

The device runs on its own thread and event loop (like a camera, it is not the server's
work): rendering and pushing ~14 MB/s through the socket never delay the server's loop.
Like a camera, the device never queues: a frame is rendered and written only when the
previous one has left the socket buffer, so a slow reader gets fewer, fresh frames. Each
frame carries its capture time in the frame code (``sim.camera.draw_code``; wall clock ms).

``camera`` is a callable giving the camera to render (1..3): PLC1's video switch
(``Simulation.video_switch``) for the one ``switched`` device, a fixed number for each of
the ``per_camera`` devices. ``drop()`` / ``restore()`` unplug and replug it (the port stays).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
import time
from collections.abc import Callable
from types import TracebackType
from typing import Any

from sim.camera import HEIGHT_PX, WIDTH_PX, CameraRenderer, draw_code
from sim.simulation import Simulation

log = logging.getLogger("amr.sim.camera")


class CameraDevice:
    """One simulated capture device (async context manager; see the module docstring)."""

    def __init__(
        self,
        sim: Simulation,
        camera: Callable[[], int],
        fps: float = 15.0,
        wall_clock_ns: Callable[[], int] = time.time_ns,
    ) -> None:
        self.sim = sim
        self.camera = camera
        self.fps = fps
        self.wall_clock_ns = wall_clock_ns
        self.renderer = CameraRenderer(sim.world)
        self.port = 0
        self.frames_sent = 0
        self.frames_skipped = 0
        self._server: asyncio.Server | None = None
        self._writers: set[asyncio.StreamWriter] = set()
        self._tasks: set[asyncio.Task[None]] = set()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._tick_waiters: list[tuple[asyncio.AbstractEventLoop, asyncio.Future[None]]] = []
        self._lock = threading.Lock()

    @property
    def url(self) -> str:
        return f"tcp://127.0.0.1:{self.port}"

    @property
    def options(self) -> dict[str, str]:
        """The PyAV/ffmpeg demuxer options that describe the stream (``format = "rawvideo"``)."""
        return {
            "video_size": f"{WIDTH_PX}x{HEIGHT_PX}",
            "pixel_format": "rgb24",
            "framerate": f"{self.fps:g}",
        }

    @property
    def connected(self) -> bool:
        return self._server is not None

    async def __aenter__(self) -> CameraDevice:
        await asyncio.to_thread(self.frame)  # compile/warm the renderer before anyone reads
        loop = asyncio.new_event_loop()
        self._loop = loop
        self._thread = threading.Thread(target=loop.run_forever, name="sim camera", daemon=True)
        self._thread.start()
        await self._on_device(self._listen())
        return self

    async def __aexit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        loop, thread = self._loop, self._thread
        if loop is None or thread is None:
            return
        await self._on_device(self._close())
        loop.call_soon_threadsafe(loop.stop)
        await asyncio.to_thread(thread.join, 5.0)
        loop.close()
        self._loop = self._thread = None

    def _on_device(self, coro: Any) -> asyncio.Future[None]:
        """Run ``coro`` on the device's loop; awaitable from the caller's loop."""
        assert self._loop is not None
        return asyncio.wrap_future(asyncio.run_coroutine_threadsafe(coro, self._loop))

    def drop(self) -> asyncio.Future[None] | None:
        """Unplug: close the listening socket and every stream (no-op when dropped).
        Returns an awaitable that is done when the device is gone."""
        if self._server is None or self._loop is None:
            return None
        return self._on_device(self._close())

    def restore(self) -> asyncio.Future[None] | None:
        """Plug back in on the same port (no-op when connected); done when it listens."""
        if self._server is not None or self._loop is None:
            return None
        return self._on_device(self._listen())

    async def next_tick(self) -> None:
        """Wait for the next frame period of any stream (a frame sent or skipped)."""
        loop = asyncio.get_running_loop()
        fut: asyncio.Future[None] = loop.create_future()
        with self._lock:
            self._tick_waiters.append((loop, fut))
        await fut

    def _ticked(self) -> None:
        with self._lock:
            waiters, self._tick_waiters = self._tick_waiters, []
        for loop, fut in waiters:
            loop.call_soon_threadsafe(_resolve, fut)

    async def _listen(self) -> None:
        if self._server is None:
            self._server = await asyncio.start_server(self._serve, "127.0.0.1", self.port)
            self.port = self._server.sockets[0].getsockname()[1]

    async def _close(self) -> None:
        server, self._server = self._server, None
        if server is not None:
            server.close()
        for writer in list(self._writers):  # each stream's loop sees it closing and ends
            writer.close()
        if self._tasks:  # never cancelled: a cancelled stream handler is logged as an error
            await asyncio.wait(list(self._tasks), timeout=2.0 / self.fps + 1.0)
        if server is not None:
            await server.wait_closed()

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        del reader  # the device only sends
        task = asyncio.current_task()
        if task is not None:
            self._tasks.add(task)
        self._writers.add(writer)
        loop = asyncio.get_running_loop()
        period = 1.0 / self.fps
        next_t = loop.time()
        try:
            while True:
                if writer.transport.get_write_buffer_size() == 0:
                    writer.write(self.frame())  # this loop is the device's own: render here
                    self.frames_sent += 1
                else:  # the reader has not taken the last frame: skip, never queue
                    self.frames_skipped += 1
                self._ticked()
                next_t += period
                delay = next_t - loop.time()
                if delay < -period:
                    next_t, delay = loop.time(), 0.0
                await asyncio.sleep(max(0.0, delay))
                if writer.is_closing():
                    break
        except (ConnectionError, OSError):
            pass
        finally:
            self._writers.discard(writer)
            if task is not None:
                self._tasks.discard(task)
            writer.close()
            with contextlib.suppress(ConnectionError, OSError, asyncio.CancelledError):
                await writer.wait_closed()

    def frame(self) -> bytes:
        """Render the selected camera now, with the frame code, as packed rgb24 bytes."""
        camera = self.camera()
        captured_ms = self.wall_clock_ns() // 1_000_000  # the "shutter": before rendering
        img = self.renderer.render(self.sim.true_pose(), camera)
        draw_code(img, captured_ms, camera)
        return img.tobytes()


def _resolve(fut: asyncio.Future[None]) -> None:
    if not fut.done():
        fut.set_result(None)
