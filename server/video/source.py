"""Capture sources behind one interface, and the latest-frame slot they fill.

A :class:`CaptureSource` opens one capture device with PyAV (ffmpeg) on its own thread and
hands each decoded frame to the event loop; ffmpeg does the capturing (V4L2 ``ioctl`` s and
buffers for ``/dev/video*``, or the simulator's raw stream over TCP,
``sim.camera_device``), so a real camera and the rendered sim camera take the same path.
The thread reopens the device after a failure (``retry_s``) and reports its link state
(``drivers.state.LinkState``) and the reason; it never raises into the server.

:class:`FrameSlot` keeps only the newest frame: consumers (the WebRTC tracks, the JPEG lane,
the recorder) wait for a frame newer than the one they last took, so a slow consumer skips
frames instead of queueing them.
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import av
import av.error
from av.video.frame import PictureType

from drivers.state import LinkState

log = logging.getLogger("amr.video")

#: Options that stop ffmpeg from reading ahead at open (``probesize``) or buffering frames.
LOW_DELAY_OPTIONS = {"fflags": "nobuffer", "probesize": "32", "analyzeduration": "0"}


def for_encoding(image: av.VideoFrame) -> av.VideoFrame:
    """The captured frame as the encoders want it, converted here on the capture thread
    (once per frame, not once per viewer, and without a hop to a worker thread and back
    for each: on a busy machine each hop costs a scheduling delay): yuv420p, and without
    the I-picture mark a decoder of an intra-only stream (rawvideo, MJPEG) puts on every
    frame, which ffmpeg's libvpx wrapper would turn into a key frame per frame."""
    out = image if image.format.name == "yuv420p" else image.reformat(format="yuv420p")
    out.pict_type = PictureType.NONE
    return out


@dataclass(frozen=True, slots=True)
class Frame:
    """One captured frame: the PyAV frame, when it arrived (host monotonic ns), the camera
    it shows (the selected one when it was captured) and its number in the slot."""

    image: av.VideoFrame
    stamp_ns: int
    camera: int
    seq: int


class FrameSlot:
    """The latest frame only (event loop thread)."""

    def __init__(self) -> None:
        self.latest: Frame | None = None
        #: The first frame's stamp: the tracks' presentation times count from it (the same
        #: for every viewer, so a frame handed to several encoders gets one pts).
        self.epoch_ns: int | None = None
        self._seq = 0
        self._changed = asyncio.Event()

    def put(self, image: av.VideoFrame, stamp_ns: int, camera: int) -> Frame:
        self._seq += 1
        if self.epoch_ns is None:
            self.epoch_ns = stamp_ns
        frame = Frame(image, stamp_ns, camera, self._seq)
        self.latest = frame
        changed, self._changed = self._changed, asyncio.Event()
        changed.set()
        return frame

    async def next_after(self, seq: int) -> Frame:
        """The newest frame with a number above ``seq`` (waits for one)."""
        while self.latest is None or self.latest.seq <= seq:
            await self._changed.wait()
        return self.latest


@dataclass(frozen=True, slots=True)
class DeviceSpec:
    """Where a capture device is and how PyAV opens it."""

    url: str
    format: str | None = "v4l2"
    options: dict[str, str] = field(default_factory=dict)


class CaptureSource:
    """One capture device read by PyAV on a thread (see the module docstring).

    Args:
        spec: the device.
        on_frame: called on the loop with each decoded frame and its arrival time (ns).
        on_link: called on the loop with the link state and the reason (None when fine).
        loop: the event loop to call back on.
        clock: monotonic ns clock for the arrival stamps.
        retry_s: wait between reopen attempts.
        timeout_s: (open, read) timeouts; a device that stops sending fails its read.
    """

    def __init__(
        self,
        spec: DeviceSpec,
        on_frame: Callable[[av.VideoFrame, int], None],
        on_link: Callable[[LinkState, str | None], None],
        loop: asyncio.AbstractEventLoop,
        clock: Callable[[], int] = time.monotonic_ns,
        retry_s: float = 0.5,
        timeout_s: tuple[float, float] = (5.0, 2.0),
    ) -> None:
        self.spec = spec
        self._on_frame = on_frame
        self._on_link = on_link
        self._loop = loop
        self._clock = clock
        self._retry_s = retry_s
        self._timeout_s = timeout_s
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.opens = 0

    def start(self) -> None:
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"capture {self.spec.url}", daemon=True)
        self._thread.start()

    async def stop(self) -> None:
        """Stop the thread (it notices within the read timeout)."""
        self._stop.set()
        thread, self._thread = self._thread, None
        if thread is not None:
            await asyncio.to_thread(thread.join, sum(self._timeout_s) + 1.0)

    def _call(self, fn: Callable[..., None], *args: Any) -> None:
        if self._stop.is_set():
            return
        try:
            self._loop.call_soon_threadsafe(fn, *args)
        except RuntimeError:  # the loop closed under us: we are shutting down
            self._stop.set()

    def _run(self) -> None:
        spec = self.spec
        while not self._stop.is_set():
            self._call(self._on_link, LinkState.CONNECTING, None)
            try:
                container = av.open(
                    spec.url,
                    format=spec.format,
                    options={**LOW_DELAY_OPTIONS, **spec.options},
                    timeout=self._timeout_s,
                )
            except (av.error.FFmpegError, OSError, ValueError) as exc:
                self._call(self._on_link, LinkState.FAULTED, f"cannot open {spec.url}: {exc}")
                self._stop.wait(self._retry_s)
                continue
            self.opens += 1
            reason = self._read(container)
            if not self._stop.is_set():
                self._call(self._on_link, LinkState.FAULTED, reason)
                self._stop.wait(self._retry_s)

    def _read(self, container: Any) -> str:
        spec = self.spec
        try:
            if not container.streams.video:
                return f"{spec.url} has no video stream"
            first = True
            for image in container.decode(video=0):
                if self._stop.is_set():
                    return "stopped"
                if first:
                    self._call(self._on_link, LinkState.CONNECTED, None)
                    first = False
                stamp_ns = self._clock()
                self._call(self._on_frame, for_encoding(image), stamp_ns)
            return f"{spec.url}: the stream ended"
        except (av.error.FFmpegError, OSError, ValueError) as exc:
            return f"{spec.url}: {exc}"
        finally:
            container.close()
