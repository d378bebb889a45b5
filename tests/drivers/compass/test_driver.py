"""Compass driver against the compass emulator over real ptys, every format; faults."""

from __future__ import annotations

import asyncio
import math
import random
import struct
from pathlib import Path

import pytest

from drivers.compass.codec import HprSentence, NmeaHeading, NmeaQuery, NmeaTransducers
from drivers.compass.driver import CompassDriver, CompassListener
from drivers.compass.emulator import XSENS_DEVICE_ID, CompassEmulator, FixedAttitude
from drivers.compass.nmea_stream import NmeaCompassParser
from drivers.compass.types import COMPASS_FORMATS, CompassFormat, CompassMsg
from drivers.compass.xsens import Mid, XsensFrame, XsensParser
from drivers.compass.xsens_data import LegacyOutputConfig, MtData
from drivers.io.emulator_host import PtyHost
from drivers.state import DeviceState, LinkState
from tests.util import MS

ATT = (0.5, 0.1, -0.05)  # yaw, pitch, roll in our convention


class Recorder(CompassListener):
    def __init__(self) -> None:
        self.msgs: list[CompassMsg] = []
        self.states: list[DeviceState] = []
        self.changed = asyncio.Event()

    def on_compass(self, msg: CompassMsg) -> None:
        self.msgs.append(msg)
        self.changed.set()

    def on_state(self, state: DeviceState) -> None:
        self.states.append(state)
        self.changed.set()

    async def wait_for(self, predicate: object, timeout_s: float = 3000 * MS) -> None:
        async def loop() -> None:
            while not predicate():  # type: ignore[operator]
                self.changed.clear()
                await self.changed.wait()

        await asyncio.wait_for(loop(), timeout_s)


class Corrupting:
    """Wraps an emulator and flips a bit in every third frame it streams."""

    def __init__(self, inner: CompassEmulator) -> None:
        self.inner = inner
        self.n = 0

    def receive(self, data: bytes) -> bytes:
        return self.inner.receive(data)

    def poll(self, now_ns: int) -> bytes:
        out = self.inner.poll(now_ns)
        if out:
            self.n += 1
            if self.n % 3 == 0:
                b = bytearray(out)
                b[len(b) // 2] ^= 0x04
                out = bytes(b)
        return out

    def next_deadline_ns(self) -> int | None:
        return self.inner.next_deadline_ns()


class Noisy:
    """Wraps an emulator and puts seeded random garbage between the frames it streams."""

    def __init__(self, inner: CompassEmulator, seed: int) -> None:
        self.inner = inner
        self.rng = random.Random(seed)

    def receive(self, data: bytes) -> bytes:
        return self.inner.receive(data)

    def poll(self, now_ns: int) -> bytes:
        out = self.inner.poll(now_ns)
        if out:
            out = self.rng.randbytes(self.rng.randrange(0, 40)) + out
        return out

    def next_deadline_ns(self) -> int | None:
        return self.inner.next_deadline_ns()


@pytest.mark.parametrize("fmt", COMPASS_FORMATS)
async def test_driver_survives_garbage_between_frames(fmt: CompassFormat) -> None:
    emulator = CompassEmulator(FixedAttitude(*ATT), fmt, rate_hz=100.0)
    rec = Recorder()
    async with PtyHost(Noisy(emulator, seed=len(fmt))) as host, CompassDriver(host.path, fmt, rec) as drv:
        await rec.wait_for(lambda: len(rec.msgs) >= 15 and drv.state.resyncs > 0)
        assert drv.state.link == LinkState.CONNECTED
    tol = 2e-3 if fmt in ("nmea", "hmr3000") else 1e-6
    # garbage can eat a frame, or (rarely) fake one with a valid checksum; the bulk is intact
    good = [m for m in rec.msgs if (m.yaw_rad, m.pitch_rad, m.roll_rad) == pytest.approx(ATT, abs=tol)]
    assert len(good) >= 0.9 * len(rec.msgs)


@pytest.mark.parametrize("fmt", COMPASS_FORMATS)
async def test_driver_reads_emulator_over_pty(fmt: CompassFormat) -> None:
    emulator = CompassEmulator(FixedAttitude(*ATT), fmt, rate_hz=50.0)
    rec = Recorder()
    async with PtyHost(emulator) as host, CompassDriver(host.path, fmt, rec):
        await rec.wait_for(lambda: len(rec.msgs) >= 10)
        await rec.wait_for(lambda: any(s.link == LinkState.CONNECTED for s in rec.states))
    tol = 2e-3 if fmt in ("nmea", "hmr3000") else 1e-6  # NMEA carries 0.1 deg
    for m in rec.msgs:
        assert (m.yaw_rad, m.pitch_rad, m.roll_rad) == pytest.approx(ATT, abs=tol)
    stamps = [m.host_stamp_ns for m in rec.msgs]
    assert stamps == sorted(stamps)
    assert rec.states[-1].link == LinkState.STOPPED
    assert all(s.checksum_errors == 0 for s in rec.states)


async def test_emulator_streams_at_the_device_rate() -> None:
    emulator = CompassEmulator(FixedAttitude(), "hmr3000", rate_hz=12.0)
    frames = 0
    t0 = 1_000_000_000
    for i in range(0, 2_000_000_000, 1_000_000):  # 2 s of 1 ms host ticks
        frames += emulator.poll(t0 + i).count(b"$PTNTHPR")
    assert frames == 24


async def test_corrupted_frames_are_counted_not_delivered() -> None:
    emulator = CompassEmulator(FixedAttitude(*ATT), "xsens-mtdata2", rate_hz=100.0)
    rec = Recorder()
    async with PtyHost(Corrupting(emulator)) as host, CompassDriver(host.path, "xsens-mtdata2", rec) as drv:
        await rec.wait_for(lambda: drv.state.checksum_errors >= 3 and len(rec.msgs) >= 6)
    assert all(m.yaw_rad == pytest.approx(ATT[0], abs=1e-6) for m in rec.msgs)


async def test_driver_recovers_after_unplug(tmp_path: Path) -> None:
    emulator = CompassEmulator(FixedAttitude(*ATT), "hmr3000", rate_hz=50.0)
    rec = Recorder()
    link = tmp_path / "compass"
    drv = CompassDriver(str(link), "hmr3000", rec, backoff_min_s=0.02, backoff_max_s=0.1)
    async with PtyHost(emulator, link=link) as host, drv:
        await rec.wait_for(lambda: len(rec.msgs) >= 3)
        host.drop()
        await rec.wait_for(lambda: drv.state.link == LinkState.FAULTED)
        assert drv.state.last_error
        before = len(rec.msgs)
        host.restore()
        await rec.wait_for(lambda: len(rec.msgs) >= before + 3 and drv.state.link == LinkState.CONNECTED)
        assert drv.state.reconnects == 1


async def test_absent_device_is_a_fault_with_a_clear_error(tmp_path: Path) -> None:
    rec = Recorder()
    missing = str(tmp_path / "no-such-tty")
    async with CompassDriver(missing, "nmea", rec, backoff_min_s=0.02) as drv:
        await rec.wait_for(lambda: drv.state.link == LinkState.FAULTED)
        assert missing in (drv.state.last_error or "")
    assert rec.msgs == []


async def test_silent_device_goes_faulted() -> None:
    rec = Recorder()

    class Mute(CompassEmulator):
        def receive(self, data: bytes) -> bytes:
            return b""  # ignores even GoToMeasurement

    mute = Mute(FixedAttitude(), "xsens-mtdata2")
    mute.streaming = False
    async with (
        PtyHost(mute) as host,
        CompassDriver(host.path, "xsens-mtdata2", rec, stale_after_s=0.1) as drv,
    ):
        await rec.wait_for(lambda: drv.state.link == LinkState.FAULTED)
        assert "no xsens-mtdata2 frames" in (drv.state.last_error or "")
        await drv.close()


@pytest.mark.parametrize("fmt", ["xsens-mtdata2", "hmr3000"])
async def test_driver_wakes_a_device_that_stopped_streaming(fmt: CompassFormat) -> None:
    emulator = CompassEmulator(FixedAttitude(*ATT), fmt, rate_hz=50.0)
    rec = Recorder()
    async with PtyHost(emulator) as host, CompassDriver(host.path, fmt, rec, stale_after_s=0.1) as drv:
        await rec.wait_for(lambda: len(rec.msgs) >= 3)
        emulator.streaming = False  # left in config mode / switched to polled output
        await rec.wait_for(lambda: drv.state.link == LinkState.FAULTED)
        n = len(rec.msgs)
        if fmt == "hmr3000":
            await rec.wait_for(lambda: len(rec.msgs) >= n + 2)  # answered queries, one per stale period
        else:
            await rec.wait_for(lambda: emulator.streaming and len(rec.msgs) >= n + 3)
            assert drv.state.link == LinkState.CONNECTED


async def test_driver_learns_the_legacy_output_configuration() -> None:
    # temperature + Euler, no sample counter, NED reference: nothing like the default layout
    cfg = LegacyOutputConfig(mode=0x0001 | 0x0004, settings=0x80000004)
    emulator = CompassEmulator(FixedAttitude(*ATT), "xsens-mtdata", rate_hz=50.0, legacy_config=cfg)
    rec = Recorder()
    async with PtyHost(emulator) as host, CompassDriver(host.path, "xsens-mtdata", rec) as drv:
        await rec.wait_for(lambda: len(rec.msgs) >= 5)
        assert drv.decoder.legacy_config == cfg
    for m in rec.msgs:
        assert (m.yaw_rad, m.pitch_rad, m.roll_rad) == pytest.approx(ATT, abs=1e-6)


def test_hmr3000_answers_queries() -> None:
    emu = CompassEmulator(FixedAttitude(-math.pi / 2, 0.0, 0.0), "hmr3000")  # facing east
    p = NmeaCompassParser()
    [hpr] = p.feed(emu.receive(NmeaQuery("HPR", proprietary=True).encode()))
    assert isinstance(hpr, HprSentence) and hpr.heading_deg == 90.0
    [hdt] = p.feed(emu.receive(NmeaQuery("HDT").encode()))
    assert hdt == NmeaHeading("HDT", 90.0)
    [xdr] = p.feed(emu.receive(NmeaQuery("XDR").encode()))
    assert isinstance(xdr, NmeaTransducers) and xdr.angle_deg("PITCH") == 0.0
    assert emu.receive(NmeaQuery("RCD", proprietary=True).encode()) == b""


def test_xsens_emulator_config_commands() -> None:
    emu = CompassEmulator(FixedAttitude(), "xsens-mtdata")
    p = XsensParser()
    assert p.feed(emu.receive(XsensFrame(Mid.GO_TO_CONFIG).encode())) == [XsensFrame(Mid.GO_TO_CONFIG_ACK)]
    assert emu.poll(10**12) == b""  # no streaming in config mode
    [did] = p.feed(emu.receive(XsensFrame(Mid.REQ_DID).encode()))
    assert did == XsensFrame(Mid.DEVICE_ID, struct.pack(">I", XSENS_DEVICE_ID))
    [mode] = p.feed(emu.receive(XsensFrame(Mid.OUTPUT_MODE).encode()))
    assert mode == XsensFrame(Mid.OUTPUT_MODE_ACK, b"\x00\x04")
    new = LegacyOutputConfig(settings=0x00000004)  # drop the sample counter
    assert p.feed(emu.receive(new.encode_settings().encode())) == [XsensFrame(Mid.OUTPUT_SETTINGS_ACK)]
    [err] = p.feed(emu.receive(XsensFrame(0x7A).encode()))
    assert err == XsensFrame(Mid.ERROR, b"\x04")
    assert p.feed(emu.receive(XsensFrame(Mid.GO_TO_MEASUREMENT).encode())) == [
        XsensFrame(Mid.GO_TO_MEASUREMENT_ACK)
    ]
    [data] = p.feed(emu.poll(10**12))
    assert len(MtData.decode(data.data, new).orientation) == 3
