"""The video service: capture device(s) -> latest frame -> WebRTC, the JPEG lane, the recorder.

Wiring (``VideoSettings.wiring``, ``docs/video.md``):

* ``switched``: one capture device behind PLC1's video switch. Selecting a camera is only
  the PLC register (written by ``server.control.commands`` through the PLC driver); the
  capture goes on and shows whatever the switch passes.
* ``per_camera``: one device per camera. The register is written the same way, and when
  the PLC reports the new camera back (``select``, called by the runtime from telemetry)
  the service closes the old device and opens the camera's own.

Nothing here writes to the PLC. The device's health is reported as the ``video`` device
(``drivers.state.DeviceState``) through ``on_state``; a device that does not open, fails or
sends nothing for ``STALE_S`` is ``faulted`` and is retried until it comes back.

The JPEG lane: clients that ask for it (``VideoFallback``) get ``VideoFrame`` binary frames
at most ``jpeg_fps`` per second, each client with its own :class:`JpegFlow`: at most a few
frames unacknowledged (``VideoAck``), the size, quality and rate sized to the goodput its
acks measure on the client's socket, less the socket's other traffic
(``server.video.jpeg_lane``), so a slow link gets the newest frame a little later, never a
queue. While an MCAP recording runs, every frame is
encoded once and recorded (``record_image`` on the recorder, ``foxglove.CompressedImage``).
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import io
import logging
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import av

from drivers.state import DeviceState, LinkState
from server.settings import VideoSettings
from server.stream import protocol as p
from server.stream import protocol_binary as pb
from server.stream.hub import ClientChannel, Hub
from server.video.jpeg_lane import JpegFlow
from server.video.source import CaptureSource, DeviceSpec, Frame, FrameSlot
from server.video.webrtc import WebRtcPeers, scaled_size

log = logging.getLogger("amr.video")

DEVICE_NAME = "video"
#: No frame for this long from an open device: a fault.
STALE_S = 1.5
VIDEO_TOPIC = "VideoFrame"


def encode_jpeg(image: av.VideoFrame, quality: int) -> bytes:
    """One frame as JPEG (Pillow; runs on a worker thread)."""
    buf = io.BytesIO()
    image.to_image().save(buf, format="JPEG", quality=quality)  # type: ignore[no-untyped-call]
    return buf.getvalue()


def encode_scaled_jpeg(image: av.VideoFrame, width: int, height: int, quality: int) -> bytes:
    """The frame scaled to ``width`` x ``height`` (AREA, which keeps the frame code's cells
    readable) as JPEG; the JPEG lane's rungs (worker thread)."""
    if (width, height) != (image.width, image.height):
        image = image.reformat(width=width, height=height, interpolation="AREA")
    return encode_jpeg(image, quality)


class VideoService:
    """See the module docstring. Create, ``await start(loop)``, ``await stop()``.

    Args:
        settings: the video settings.
        devices: one ``DeviceSpec`` (switched) or three (per camera, camera 1 first).
        hub: to publish ``VideoState`` and reach clients' channels.
        on_state: the runtime's device-health listener.
        recorder: returns the running MCAP recorder or None.
        clock: monotonic ns clock.
    """

    def __init__(
        self,
        settings: VideoSettings,
        devices: list[DeviceSpec],
        hub: Hub,
        on_state: Callable[[DeviceState], None],
        recorder: Callable[[], Any] = lambda: None,
        clock: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        expected = 1 if settings.wiring == "switched" else 3
        if len(devices) != expected:
            raise ValueError(f"{settings.wiring} wiring takes {expected} device(s), got {len(devices)}")
        self.settings = settings
        self.devices = devices
        self.hub = hub
        self._on_state = on_state
        self._recorder = recorder
        self._clock = clock
        self.slot = FrameSlot()
        self.peers = WebRtcPeers(self.slot, settings.max_webrtc_viewers)
        self.camera = 1
        self.fallback: dict[str, tuple[ClientChannel, JpegFlow]] = {}
        self.link = LinkState.CONNECTING
        self.last_error: str | None = None
        self.reconnects = 0
        self.frames = 0
        self.jpeg_frames_sent = 0
        self.images_recorded = 0
        self._arrivals: deque[int] = deque(maxlen=64)
        self._source: CaptureSource | None = None
        self._device_index = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._tasks: list[asyncio.Task[None]] = []
        self._negotiations: set[asyncio.Task[None]] = set()
        self._last_state: p.VideoState | None = None

    # ------------------------------------------------------------------ lifecycle
    async def start(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._open(0)
        self._tasks = [
            asyncio.create_task(self._watch(), name="video watchdog"),
            asyncio.create_task(self._jpeg_lane(), name="video jpeg"),
        ]

    async def stop(self) -> None:
        for t in [*self._tasks, *self._negotiations]:
            t.cancel()
        for t in [*self._tasks, *self._negotiations]:
            with contextlib.suppress(asyncio.CancelledError):
                await t
        self._tasks = []
        await self.peers.close_all()
        if self._source is not None:
            source, self._source = self._source, None
            await source.stop()

    @property
    def device(self) -> DeviceSpec:
        """The capture device open now (``per_camera``: the selected camera's)."""
        return self.devices[self._device_index]

    def _open(self, index: int) -> None:
        assert self._loop is not None
        self._device_index = index
        self._source = CaptureSource(
            self.devices[index], self._on_frame, self._on_link, self._loop, self._clock
        )
        self._source.start()

    async def _switch_device(self, index: int) -> None:
        old, self._source = self._source, None
        if old is not None:
            await old.stop()
        self._open(index)

    # ------------------------------------------------------------------ camera selection
    def select(self, camera: int) -> None:
        """The PLC reports ``camera`` as selected: in ``per_camera`` wiring, capture from its
        device. (The register itself is written by the control path, never here.)"""
        if camera not in (1, 2, 3) or camera == self.camera:
            return
        self.camera = camera
        if self.settings.wiring == "per_camera" and self._loop is not None:
            task = asyncio.create_task(self._switch_device(camera - 1), name="video switch")
            self._negotiations.add(task)
            task.add_done_callback(self._negotiations.discard)
        self.publish_state()

    # ------------------------------------------------------------------ capture callbacks
    def _on_frame(self, image: av.VideoFrame, stamp_ns: int) -> None:
        self.frames += 1
        self._arrivals.append(stamp_ns)
        self.slot.put(image, stamp_ns, self.camera)

    def _on_link(self, link: LinkState, reason: str | None) -> None:
        if link == LinkState.CONNECTED and self.link != LinkState.CONNECTED and self.frames:
            self.reconnects += 1
        if link == LinkState.CONNECTING and self.link == LinkState.FAULTED:
            return  # keep showing the fault while retrying
        self._set_link(link, reason)

    def _set_link(self, link: LinkState, reason: str | None) -> None:
        changed = (link, reason) != (self.link, self.last_error)
        self.link, self.last_error = link, reason
        if changed:
            if link == LinkState.FAULTED:
                log.warning("video device fault: %s", reason)
            self._report()

    def fps_hz(self) -> float:
        a = self._arrivals
        if self.link != LinkState.CONNECTED or len(a) < 2 or self._clock() - a[-1] > STALE_S * 1e9:
            return 0.0
        return (len(a) - 1) / max((a[-1] - a[0]) * 1e-9, 1e-9)

    def _report(self) -> None:
        self._on_state(
            DeviceState(
                DEVICE_NAME, self.link, self.last_error, self.fps_hz(), 0, 0, self.reconnects, self._clock()
            )
        )
        self.publish_state()

    def state_message(self) -> p.VideoState:
        s = self.settings
        return p.VideoState(
            self.camera,
            s.wiring,
            self.link.value,  # type: ignore[arg-type]
            self.last_error,
            round(self.fps_hz(), 1),
            s.width,
            s.height,
            s.webrtc,
            s.jpeg_fps,
        )

    def publish_state(self) -> None:
        msg = self.state_message()
        if msg != self._last_state:
            self._last_state = msg
            self.hub.publish("VideoState", p.encode_json(msg))

    async def _watch(self) -> None:
        """Stale frames are a fault; health goes out once a second."""
        ticks = 0
        while True:
            await asyncio.sleep(0.25)
            ticks += 1
            last = self._arrivals[-1] if self._arrivals else None
            if self.link == LinkState.CONNECTED and (last is None or self._clock() - last > STALE_S * 1e9):
                self._set_link(LinkState.FAULTED, f"no frames for {STALE_S:g} s")
            elif self.link == LinkState.FAULTED and last is not None and self._clock() - last < 0.5e9:
                self._set_link(LinkState.CONNECTED, None)
            if ticks % 4 == 0:
                self._report()

    # ------------------------------------------------------------------ clients
    def offer(self, ch: ClientChannel, sdp: str) -> str | None:
        """A client's ``VideoOffer``: answered asynchronously with ``VideoAnswer`` or ``Error``."""
        if not self.settings.webrtc:
            return "WebRTC is disabled on this server; use the JPEG lane"
        task = asyncio.create_task(self._answer(ch, sdp), name=f"webrtc answer {ch.id}")
        self._negotiations.add(task)
        task.add_done_callback(self._negotiations.discard)
        return None

    async def _answer(self, ch: ClientChannel, sdp: str) -> None:
        try:
            answer = await self.peers.answer(ch.id, sdp)
        except ValueError as exc:
            ch.push_event(p.encode_json(p.Error(str(exc), "VideoOffer")))
            return
        if ch.closed:
            await self.peers.close(ch.id)
            return
        ch.push_event(p.encode_json(p.VideoAnswer(answer)))

    def set_fallback(self, ch: ClientChannel, on: bool) -> None:
        if on:
            if ch.id not in self.fallback:
                self.fallback[ch.id] = (ch, JpegFlow(max_fps=self.settings.jpeg_fps))
        else:
            self.fallback.pop(ch.id, None)

    def ack(self, client_id: str, seq: int) -> None:
        """The client drew JPEG-lane frame ``seq`` (``VideoAck``)."""
        entry = self.fallback.get(client_id)
        if entry is not None:
            entry[1].on_ack(seq, self._clock())

    def stop_client(self, client_id: str) -> None:
        """The client stopped watching or went away: close its peer, leave the JPEG lane."""
        self.fallback.pop(client_id, None)
        if client_id in self.peers.peers:
            task = asyncio.create_task(self.peers.close(client_id), name="webrtc close")
            self._negotiations.add(task)
            task.add_done_callback(self._negotiations.discard)

    async def _jpeg_lane(self) -> None:
        seq = 0
        while True:
            frame = await self.slot.next_after(seq)
            seq = frame.seq
            recorder = self._recorder()
            if recorder is not None:
                try:
                    jpeg = await asyncio.to_thread(encode_jpeg, frame.image, self.settings.jpeg_quality)
                except (ValueError, OSError) as exc:
                    log.warning("JPEG encoding failed: %s", exc)
                else:
                    self._record(recorder, frame, jpeg)
            await self._send_jpeg(frame)

    def _record(self, recorder: Any, frame: Frame, jpeg: bytes) -> None:
        try:
            recorder.record_image(frame.stamp_ns, jpeg, frame.camera)
            self.images_recorded += 1
        except Exception:  # a recorder failure must not stop the video
            log.exception("recording a camera frame failed")

    async def _send_jpeg(self, frame: Frame) -> None:
        """The frame to every fallback client whose flow admits it, at its rung (each size
        and quality encoded once per frame)."""
        encoded: dict[tuple[int, int, int], bytes] = {}
        for cid, (ch, flow) in list(self.fallback.items()):
            if ch.closed:
                self.fallback.pop(cid, None)
                continue
            # The previous frame still waits in the channel (the socket is slow): skip.
            if ch.has_unsent(VIDEO_TOPIC) or not flow.admit(frame.stamp_ns, self._clock(), ch.bytes_sent):
                continue
            rung = flow.rung
            w, h = scaled_size(frame.image.width, frame.image.height, rung)
            key = (w, h, rung.quality)
            if key not in encoded:
                try:
                    jpeg = await asyncio.to_thread(encode_scaled_jpeg, frame.image, w, h, rung.quality)
                except (ValueError, OSError) as exc:
                    log.warning("JPEG encoding failed: %s", exc)
                    return
                encoded[key] = jpeg
            jpeg = encoded[key]
            n = flow.on_sent(len(jpeg), self._clock())
            data = pb.encode(pb.VideoFrame(frame.stamp_ns, w, h, frame.camera, jpeg, n))
            ch.put(VIDEO_TOPIC, data, functools.partial(flow.on_written, n))
            self.jpeg_frames_sent += 1
