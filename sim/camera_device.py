"""A simulated capture device: rendered camera frames as a raw video stream on loopback TCP.

The server's capture source opens it with PyAV exactly as it opens a V4L2 device, only with
``format = "rawvideo"`` and the URL ``tcp://127.0.0.1:<port>`` (``CameraDevice.url``,
``CameraDevice.options``): the frames then take the same path to the browser as a real
camera's. Frames are packed ``rgb24``, ``WIDTH_PX`` x ``HEIGHT_PX``, one after another.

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
import time
from collections.abc import Callable
from types import TracebackType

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
        self._tick = asyncio.Event()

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
        await self._listen()
        return self

    async def __aexit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        await self._close()

    def drop(self) -> asyncio.Task[None] | None:
        """Unplug: close the listening socket and every stream (no-op when dropped).
        Returns the closing task (await it to know the device is gone)."""
        if self._server is None:
            return None
        return asyncio.get_running_loop().create_task(self._close())

    def restore(self) -> asyncio.Task[None] | None:
        """Plug back in on the same port (no-op when connected); returns the opening task."""
        if self._server is not None:
            return None
        return asyncio.get_running_loop().create_task(self._listen())

    async def next_tick(self) -> None:
        """Wait for the next frame period of any stream (a frame sent or skipped)."""
        await self._tick.wait()
        self._tick.clear()

    async def _listen(self) -> None:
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
                    frame = await asyncio.to_thread(self.frame)
                    writer.write(frame)
                    self.frames_sent += 1
                else:  # the reader has not taken the last frame: skip, never queue
                    self.frames_skipped += 1
                self._tick.set()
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
