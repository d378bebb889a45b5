"""The latest-frame slot and the PyAV capture source (on the simulated capture device)."""

from __future__ import annotations

import asyncio

import av

from drivers.state import LinkState
from server.video.source import CaptureSource, DeviceSpec, FrameSlot
from sim.camera import read_code
from sim.camera_device import CameraDevice
from sim.simulation import SimConfig, Simulation
from tests.util import MS

WAIT_S = 20_000 * MS


async def test_the_slot_hands_out_only_the_newest_frame() -> None:
    slot = FrameSlot()
    img = av.VideoFrame(width=8, height=8, format="rgb24")
    waiter = asyncio.ensure_future(slot.next_after(0))
    await asyncio.sleep(0)
    assert not waiter.done()  # nothing yet: it waits
    for stamp in (10, 20, 30):
        slot.put(img, stamp, 2)
    first = await asyncio.wait_for(waiter, WAIT_S)
    assert first.seq == 3  # woken by the first put, it still gets the newest
    newest = await slot.next_after(0)
    assert (newest.seq, newest.stamp_ns, newest.camera) == (3, 30, 2)  # 1 and 2 were skipped
    later = asyncio.ensure_future(slot.next_after(3))
    await asyncio.sleep(0)
    assert not later.done()
    slot.put(img, 40, 1)
    assert (await asyncio.wait_for(later, WAIT_S)).seq == 4


async def test_capture_source_delivers_frames_reports_its_link_and_stops() -> None:
    sim = Simulation(SimConfig())
    frames: asyncio.Queue[tuple[av.VideoFrame, int]] = asyncio.Queue()
    links: list[tuple[LinkState, str | None]] = []
    async with CameraDevice(sim, lambda: 1) as dev:
        source = CaptureSource(
            DeviceSpec(dev.url, "rawvideo", dev.options),
            lambda f, t: frames.put_nowait((f, t)),
            lambda link, why: links.append((link, why)),
            asyncio.get_running_loop(),
        )
        source.start()
        try:
            image, stamp = await asyncio.wait_for(frames.get(), WAIT_S)
            # The device sends rgb24; the frame arrives ready for the encoders: yuv420p, and
            # without the rawvideo decoder's I-picture mark (it would make a key frame).
            assert (image.width, image.height, image.format.name) == (640, 480, "yuv420p")
            assert image.pict_type == av.video.frame.PictureType.NONE
            assert read_code(image.to_ndarray(format="rgb24")) is not None  # the picture survives
            assert stamp > 0
            assert links[:2] == [(LinkState.CONNECTING, None), (LinkState.CONNECTED, None)]
        finally:
            await source.stop()
        assert source.opens == 1
