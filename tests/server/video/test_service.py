"""The video service on the simulated capture devices: real PyAV capture over loopback TCP,
camera switching for both wirings, device faults, the JPEG lane, the recorder feed."""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
from collections.abc import AsyncIterator, Callable
from typing import Any

import pytest

from drivers.state import DeviceState, LinkState
from mapping.grid import OccupancyGrid
from server.settings import VideoSettings
from server.stream import protocol_binary as pb
from server.stream.hub import ClientChannel, Hub
from server.stream.mapstream import MapStream
from server.video.service import VIDEO_TOPIC, VideoService
from server.video.source import DeviceSpec
from sim.camera import read_code
from sim.camera_device import CameraDevice
from sim.simulation import SimConfig, Simulation
from tests.util import MS

WAIT_S = 20_000 * MS


class Health:
    """The service's device-health listener; ``changed`` is set on every report."""

    def __init__(self) -> None:
        self.states: list[DeviceState] = []
        self.changed = asyncio.Event()

    def __call__(self, state: DeviceState) -> None:
        self.states.append(state)
        self.changed.set()

    @property
    def link(self) -> LinkState | None:
        return self.states[-1].link if self.states else None


def frame_camera(service: VideoService) -> int | None:
    f = service.slot.latest
    if f is None:
        return None
    code = read_code(f.image.to_ndarray(format="rgb24"))
    return None if code is None else code[1]


async def until(service: VideoService, health: Health, cond: Callable[[], bool], what: str) -> None:
    """Re-check ``cond`` after every captured frame and every health report."""

    async def wait() -> None:
        while not cond():
            latest = service.slot.latest
            frame = asyncio.ensure_future(service.slot.next_after(latest.seq if latest else 0))
            report = asyncio.ensure_future(health.changed.wait())
            _, pending = await asyncio.wait({frame, report}, return_when=asyncio.FIRST_COMPLETED)
            for task in pending:
                task.cancel()
            health.changed.clear()

    try:
        await asyncio.wait_for(wait(), WAIT_S)
    except TimeoutError:
        pytest.fail(f"timed out waiting for {what}")


@pytest.fixture
def hub() -> Hub:
    return Hub(MapStream(OccupancyGrid))


@contextlib.asynccontextmanager
async def running(
    hub: Hub, wiring: str, recorder: Any = None, **kw: Any
) -> AsyncIterator[tuple[VideoService, Simulation, list[CameraDevice], Health]]:
    sim = Simulation(SimConfig())
    if wiring == "switched":
        devices = [CameraDevice(sim, lambda: sim.video_switch)]
    else:
        devices = [CameraDevice(sim, lambda n=n: n) for n in (1, 2, 3)]  # type: ignore[misc]
    for d in devices:
        await d.__aenter__()
    health = Health()
    settings = dataclasses.replace(VideoSettings(), wiring=wiring, **kw)  # type: ignore[arg-type]
    specs = [DeviceSpec(d.url, "rawvideo", d.options) for d in devices]
    service = VideoService(settings, specs, hub, health, lambda: recorder)
    await service.start()
    try:
        yield service, sim, devices, health
    finally:
        await service.stop()
        for d in devices:
            await d.__aexit__(None, None, None)


async def test_per_camera_wiring_captures_from_the_selected_cameras_device(hub: Hub) -> None:
    async with running(hub, "per_camera") as (service, _sim, devices, health):
        await until(service, health, lambda: frame_camera(service) == 1, "camera 1's frames")
        assert health.link == LinkState.CONNECTED
        service.select(2)  # the PLC reported camera 2
        await until(service, health, lambda: frame_camera(service) == 2, "camera 2's device")
        assert devices[0].frames_sent > 0 and devices[1].frames_sent > 0
        assert devices[2].frames_sent == 0  # only the selected device is open
        assert service.slot.latest is not None and service.slot.latest.camera == 2


async def test_switched_wiring_keeps_one_device_and_shows_what_the_switch_passes(hub: Hub) -> None:
    async with running(hub, "switched") as (service, sim, _devices, health):
        await until(service, health, lambda: frame_camera(service) == 1, "camera 1's frames")
        source = service._source
        assert source is not None
        sim.video_switch = 3  # the PLC switched the transmitter to camera 3
        service.select(3)
        await until(service, health, lambda: frame_camera(service) == 3, "camera 3 through the switch")
        assert service._source is source and source.opens == 1  # the capture went on


async def test_unplugged_device_is_a_fault_and_the_capture_resumes(hub: Hub) -> None:
    async with running(hub, "switched") as (service, _sim, devices, health):
        await until(service, health, lambda: health.link == LinkState.CONNECTED, "connected")
        devices[0].drop()
        await until(service, health, lambda: health.link == LinkState.FAULTED, "the fault")
        assert health.states[-1].name == "video" and health.states[-1].last_error
        seq = service.slot.latest.seq if service.slot.latest else 0
        devices[0].restore()
        await until(service, health, lambda: health.link == LinkState.CONNECTED, "reconnected")
        await until(
            service,
            health,
            lambda: service.slot.latest is not None and service.slot.latest.seq > seq + 3,
            "new frames",
        )
        assert service.reconnects >= 1


async def test_a_missing_v4l2_device_is_a_fault_not_a_crash(hub: Hub) -> None:
    health = Health()
    service = VideoService(VideoSettings(), [DeviceSpec("/dev/video-none", "v4l2")], hub, health)
    await service.start()
    try:
        await until(service, health, lambda: health.link == LinkState.FAULTED, "the fault")
        assert "cannot open /dev/video-none" in (health.states[-1].last_error or "")
        assert service.state_message().link == "faulted"
    finally:
        await service.stop()


async def test_jpeg_lane_is_flow_controlled_and_the_recorder_gets_every_frame(hub: Hub) -> None:
    class Rec:
        def __init__(self) -> None:
            self.images: list[tuple[int, bytes, int]] = []

        def record_image(self, stamp_ns: int, jpeg: bytes, camera: int) -> None:
            self.images.append((stamp_ns, jpeg, camera))

        def more(self, k: int) -> Callable[[], bool]:
            """True once more than ``k`` frames were recorded after now."""
            n = len(self.images)
            return lambda: len(self.images) > n + k

    def video_frames(ch: ClientChannel) -> list[pb.VideoFrame]:
        out = []
        for f in ch.take_batch():
            if isinstance(f, bytes) and f[0] == pb.FrameKind.VIDEO_FRAME:
                msg = pb.decode(f)
                assert isinstance(msg, pb.VideoFrame)
                out.append(msg)
        return out

    rec = Rec()
    async with running(hub, "switched", recorder=rec, jpeg_fps=5.0) as (service, _sim, _devices, health):
        ch: ClientChannel = hub.connect("vera", "viewer")
        service.set_fallback(ch, True)
        await until(service, health, lambda: service.jpeg_frames_sent >= 1, "a JPEG frame")
        # Nobody takes it from the channel (a slow socket): nothing more is encoded or queued.
        n = len(rec.images)
        await until(service, health, lambda: len(rec.images) > n + 5, "more recorded frames")
        assert service.jpeg_frames_sent == 1
        got = video_frames(ch)
        assert len(got) == 1 and got[0].jpeg[:2] == b"\xff\xd8" and got[0].camera == 1
        # Nothing measured yet: it starts small (docs/video.md, JPEG lane).
        assert got[0].width <= 320 and got[0].seq == 1
        flow = service.fallback[ch.id][1]
        assert (got[0].width, got[0].height) == (flow.rung.width, flow.rung.height)
        # Taken but never acknowledged: one more per half ack timeout (1 s), at most the
        # window (3) in flight.
        await until(service, health, rec.more(3), "more recorded frames")
        assert video_frames(ch) == []  # before the first ack, one frame at a time
        while len(got) < 3:
            await until(service, health, rec.more(0), "a recorded frame")
            got += video_frames(ch)
        assert [f.seq for f in got] == [1, 2, 3]
        waiting = flow.in_flight  # the first may have been given up on (2 s) by now
        assert 2 <= waiting <= 3
        # Acknowledged: the next frames go out, at no more than jpeg_fps.
        for f in got:
            service.ack(ch.id, f.seq)
        service.ack(ch.id, 777)  # unknown numbers are ignored
        assert flow.in_flight == 0 and flow.acked == waiting
        acked_at = len(rec.images)
        while flow.sent < 8:
            await until(service, health, rec.more(0), "a recorded frame")
            for f in video_frames(ch):
                service.ack(ch.id, f.seq)
        captured = len(rec.images) - acked_at
        assert captured >= 2 * (flow.sent - 3) - 2  # 5/s of the 15 captured (the sim renders 15)
        assert len(rec.images) > 2 * service.jpeg_frames_sent  # recorded at the capture rate
        service.set_fallback(ch, False)
        sent = service.jpeg_frames_sent
        n = len(rec.images)
        await until(service, health, lambda: len(rec.images) > n + 5, "more recorded frames")
        assert service.jpeg_frames_sent == sent
        assert VIDEO_TOPIC == "VideoFrame"
