"""The simulated capture device: raw rgb24 frames on loopback TCP, never queued, unpluggable."""

from __future__ import annotations

import asyncio

import numpy as np

from sim.camera import HEIGHT_PX, WIDTH_PX, read_code
from sim.camera_device import CameraDevice
from sim.simulation import SimConfig, Simulation
from tests.util import MS

FRAME_BYTES = WIDTH_PX * HEIGHT_PX * 3
WAIT_S = 10_000 * MS


async def read_frame(reader: asyncio.StreamReader) -> np.ndarray:
    data = await asyncio.wait_for(reader.readexactly(FRAME_BYTES), WAIT_S)
    return np.frombuffer(data, dtype=np.uint8).reshape(HEIGHT_PX, WIDTH_PX, 3)


async def test_frames_show_the_switched_camera_with_the_capture_time() -> None:
    sim = Simulation(SimConfig())
    async with CameraDevice(sim, lambda: sim.video_switch, wall_clock_ns=lambda: 1_234_567_000_000) as dev:
        assert dev.options == {"video_size": "640x480", "pixel_format": "rgb24", "framerate": "15"}
        reader, writer = await asyncio.open_connection("127.0.0.1", dev.port)
        assert read_code(await read_frame(reader)) == (1_234_567 % 2**32, 1)
        sim.video_switch = 3
        codes = [read_code(await read_frame(reader)) for _ in range(3)]
        assert codes[-1] == (1_234_567 % 2**32, 3)
        writer.close()


async def test_a_reader_that_does_not_read_gets_frames_skipped_not_queued() -> None:
    sim = Simulation(SimConfig())
    async with CameraDevice(sim, lambda: 1, fps=30.0) as dev:
        reader, writer = await asyncio.open_connection("127.0.0.1", dev.port)
        writer.transport.pause_reading()  # type: ignore[attr-defined]  # a stuck consumer
        while dev.frames_skipped < 5:
            await asyncio.wait_for(dev.next_tick(), WAIT_S)
        assert dev.frames_sent < 10  # what the socket buffers hold, no more
        writer.close()
        del reader


async def test_drop_refuses_connections_and_restore_serves_on_the_same_port() -> None:
    sim = Simulation(SimConfig())
    async with CameraDevice(sim, lambda: 2) as dev:
        port = dev.port
        reader, writer = await asyncio.open_connection("127.0.0.1", port)
        await read_frame(reader)
        dropping = dev.drop()
        assert dropping is not None
        await asyncio.wait_for(dropping, WAIT_S)
        assert not dev.connected and dev.drop() is None
        try:
            await asyncio.open_connection("127.0.0.1", port)
            raise AssertionError("a dropped device accepted a connection")
        except OSError:
            pass
        restoring = dev.restore()
        assert restoring is not None
        await asyncio.wait_for(restoring, WAIT_S)
        assert dev.connected and dev.restore() is None
        reader, writer = await asyncio.open_connection("127.0.0.1", port)
        assert read_code(await read_frame(reader)) is not None
        assert dev.port == port
        writer.close()
