"""The laser driver against our emulator over real ptys: modes, clusters, faults, noise."""

from __future__ import annotations

import asyncio
import itertools
import random
from collections.abc import Callable
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest

from drivers.io.emulator_host import PtyHost
from drivers.laser.codec import encode_status
from drivers.laser.driver import LaserDriver, LaserListener, TimestampMapper
from drivers.laser.emulator import LaserEmulator, cluster_values
from drivers.laser.messages import LaserScanMsg
from drivers.laser.scenes import STEPS
from drivers.state import DeviceState, LinkState
from tests.util import MS

WAIT = 5000 * MS


class Recording:
    """A different scan every call, remembered so tests can check what arrived."""

    def __init__(self) -> None:
        self.history: list[npt.NDArray[np.uint32]] = []
        self._rng = np.random.default_rng(3)

    def ranges_mm(self, now_ns: int) -> npt.NDArray[np.uint32]:
        r = self._rng.integers(0, 5600, STEPS).astype(np.uint32)
        r[self._rng.integers(0, STEPS, 20)] = 7  # some error codes too
        self.history.append(r)
        return r


class Collector(LaserListener):
    def __init__(self) -> None:
        self.scans: list[LaserScanMsg] = []
        self.states: list[DeviceState] = []
        self._waiters: list[tuple[Callable[[], bool], asyncio.Future[None]]] = []

    def on_scan(self, scan: LaserScanMsg) -> None:
        self.scans.append(scan)
        self._check()

    def on_state(self, state: DeviceState) -> None:
        self.states.append(state)
        self._check()

    def _check(self) -> None:
        for cond, fut in self._waiters:
            if not fut.done() and cond():
                fut.set_result(None)

    async def until(self, cond: Callable[[], bool], limit_s: float = WAIT) -> None:
        fut: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        self._waiters.append((cond, fut))
        self._check()
        async with asyncio.timeout(limit_s):
            await fut

    def links(self) -> list[LinkState]:
        return [s.link for s in self.states]


def expected_scans(source: Recording, first: int, last: int, cluster: int) -> list[list[int]]:
    return [cluster_values(r, first, last, cluster).tolist() for r in source.history]


@pytest.mark.parametrize("mode", ["GD", "MD"])
@pytest.mark.parametrize("cluster", [1, 3])
async def test_every_scan_arrives_intact_over_a_pty(mode: str, cluster: int) -> None:
    source = Recording()
    emu = LaserEmulator(source)
    got = Collector()
    async with PtyHost(emu) as host:
        driver = LaserDriver(host.path, got, mode=mode, cluster=cluster, poll_hz=50)
        async with driver:
            await got.until(lambda: len(got.scans) >= 6)
        sent = expected_scans(source, 44, 725, cluster)
    received = [s.ranges_mm.tolist() for s in got.scans]
    assert len(received) >= 6 and len(sent[0]) == (682 if cluster == 1 else 228)
    assert received == sent[: len(received)]  # in order, none missing, none altered
    assert len(sent) - len(received) <= 1  # at most the one in flight when we stopped
    assert driver.gaps == 0 and driver.parser.checksum_errors == 0
    scan = got.scans[0]
    assert (scan.first_step, scan.last_step, scan.cluster) == (44, 725, cluster)
    assert driver.version is not None and driver.version.product == "SOKUIKI Sensor URG-04LX"
    assert driver.params is not None and driver.params.afrt == 384
    assert got.links()[:2] == [LinkState.CONNECTING, LinkState.CONNECTED]
    assert got.links()[-1] == LinkState.STOPPED


async def test_md_stamps_follow_the_device_timer_across_the_wrap() -> None:
    emu = LaserEmulator(Recording(), timer_start_ms=(1 << 24) - 250)
    got = Collector()
    async with PtyHost(emu) as host, LaserDriver(host.path, got, mode="MD"):
        await got.until(lambda: len(got.scans) >= 6)
    device = [s.device_stamp_ms for s in got.scans]
    host_ns = [s.host_stamp_ns for s in got.scans]
    assert any(b < a for a, b in itertools.pairwise(device))  # the timer wrapped
    steps = np.diff(host_ns)
    assert np.all(steps > 0)
    # host stamps follow the device timer (the first may move while the offset settles)
    assert abs(np.median(steps) - 100_000_000) < 5_000_000


def test_timestamp_mapper_unwraps_and_keeps_the_smallest_delay() -> None:
    m = TimestampMapper()
    wrap = 1 << 24
    assert m.map(wrap - 100, received_ns=5_000_000_000) == 5_000_000_000
    # 100 ms later on the device, received 30 ms later than the first one's delay
    t = m.map(0, received_ns=5_130_000_000)
    assert t == 5_100_000_000
    # a faster delivery lowers the offset for everything after
    assert m.map(100, received_ns=5_190_000_000) == 5_190_000_000
    m.reset()
    assert m.map(0, received_ns=7, latency_ns=2) == 5


@pytest.mark.parametrize("scip1", [False, True])
async def test_fault_pty_closed_under_the_driver_and_reopened(tmp_path: Path, scip1: bool) -> None:
    # restore() power-cycles the emulator: with scip1 it comes back in SCIP 1.1 as well
    emu = LaserEmulator(Recording(), boot_scip1=scip1)
    got = Collector()
    async with PtyHost(emu, link=tmp_path / "ttyLASER") as host:
        driver = LaserDriver(host.path, got, mode="MD", backoff_s=0.02, max_backoff_s=0.05)
        async with driver:
            await got.until(lambda: len(got.scans) >= 2)
            host.drop()
            await got.until(lambda: LinkState.FAULTED in got.links())
            fault = next(s for s in got.states if s.link == LinkState.FAULTED)
            assert fault.last_error is not None
            assert any(why in fault.last_error for why in ("I/O error", "end of file", "no such device"))
            before = len(got.scans)
            host.restore()
            await got.until(lambda: len(got.scans) >= before + 3)
            assert driver.reconnects == 1 and driver.state.link == LinkState.CONNECTED
            assert driver.state.last_error is None
    assert list(emu.commands_seen).count("SCIP2.0") == (2 if scip1 else 0)


class Noisy:
    """Wraps the emulator and corrupts its spontaneous output: bit flips and junk."""

    def __init__(self, inner: LaserEmulator, seed: int) -> None:
        self.inner = inner
        self.rng = random.Random(seed)
        self.corrupted = 0

    def receive(self, data: bytes) -> bytes:
        return self.inner.receive(data)

    def poll(self, now_ns: int) -> bytes:
        out = bytearray(self.inner.poll(now_ns))
        if out and self.rng.random() < 0.5:
            self.corrupted += 1
            if self.rng.random() < 0.5:
                bit = self.rng.randrange(len(out) * 8)
                out[bit // 8] ^= 1 << (bit % 8)
            else:
                at = self.rng.randrange(len(out))
                out[at:at] = bytes(self.rng.randrange(256) for _ in range(self.rng.randrange(1, 300)))
        return bytes(out)

    def next_deadline_ns(self) -> int | None:
        return self.inner.next_deadline_ns()


@pytest.mark.parametrize("seed", [1, 2])
async def test_garbage_and_bit_flips_are_counted_and_never_stop_the_driver(seed: int) -> None:
    source = Recording()
    noisy = Noisy(LaserEmulator(source), seed)
    got = Collector()
    async with PtyHost(noisy) as host:
        driver = LaserDriver(host.path, got, mode="MD")
        async with driver:
            await got.until(lambda: len(got.scans) >= 8 and noisy.corrupted >= 4, limit_s=2 * WAIT)
            assert driver.state.link == LinkState.CONNECTED
            assert driver.parser.checksum_errors + driver.parser.resyncs >= 1
            assert driver.parser.buffered <= driver.parser.max_reply_bytes
    sent = [r for r in expected_scans(source, 44, 725, 1)]
    for scan in got.scans:  # whatever was delivered is exactly something that was sent
        assert scan.ranges_mm.tolist() in sent
    state = got.states[-1]
    assert state.checksum_errors + state.resyncs >= 1


async def test_scip1_boot_and_stuck_time_adjust_mode_are_handled() -> None:
    emu = LaserEmulator(Recording(), boot_scip1=True)
    got = Collector()
    async with PtyHost(emu) as host:
        async with LaserDriver(host.path, got, mode="GD", poll_hz=50):
            await got.until(lambda: len(got.scans) >= 1)
        assert list(emu.commands_seen)[:3] == ["QT", "SCIP2.0", "QT"]
        emu.receive(b"TM0\n")  # leave the sensor in time-adjust mode
        got2 = Collector()
        async with LaserDriver(host.path, got2, mode="GD", poll_hz=50):
            await got2.until(lambda: len(got2.scans) >= 1)
        assert "TM2" in emu.commands_seen


async def test_startup_sequence_bit_rate_change_and_clean_shutdown() -> None:
    emu = LaserEmulator(Recording())
    got = Collector()
    async with PtyHost(emu) as host:
        driver = LaserDriver(host.path, got, mode="MD", target_baud=115200)
        async with driver:
            await got.until(lambda: len(got.scans) >= 1)
            assert emu.baud == 115200
        for _ in range(200):  # the emulator reads the farewell a moment after we close
            if list(emu.commands_seen)[-2:] == ["QT", "RS"]:
                break
            await asyncio.sleep(5 * MS)
        seen = list(emu.commands_seen)
    assert seen[:7] == ["QT", "SS115200", "VV", "PP", "II", "BM", "MD0044072501000"]
    assert seen[-2:] == ["QT", "RS"]
    assert not emu.laser_on and driver.status is not None


class BrokenLaser(LaserEmulator):
    def _bm(self, line: bytes, params: str, tag: str) -> bytes:
        return line + b"\n01Q\n\n"


async def test_device_status_errors_are_reported_with_their_meaning() -> None:
    got = Collector()
    async with PtyHost(BrokenLaser(Recording())) as host, LaserDriver(host.path, got, backoff_s=0.01):
        await got.until(lambda: LinkState.FAULTED in got.links())
    fault = next(s for s in got.states if s.link == LinkState.FAULTED)
    assert fault.last_error == "BM failed with status '01': unable to control the laser due to a malfunction"


async def test_absent_device_faults_and_keeps_retrying(tmp_path: Path) -> None:
    got = Collector()
    async with LaserDriver(str(tmp_path / "ttyACM9"), got, backoff_s=0.01, max_backoff_s=0.02):
        await got.until(lambda: got.links().count(LinkState.FAULTED) >= 3)
    assert "no such device" in (got.states[-2].last_error or "")


async def test_tcp_transport_works_too() -> None:
    from drivers.io.emulator_host import TcpHost

    source = Recording()
    got = Collector()
    async with (
        TcpHost(LaserEmulator(source)) as host,
        LaserDriver(host.url, got, mode="GD", cluster=3, poll_hz=50),
    ):
        await got.until(lambda: len(got.scans) >= 3)
    assert [s.ranges_mm.tolist() for s in got.scans] == expected_scans(source, 44, 725, 3)[: len(got.scans)]


class TroubledLaser(LaserEmulator):
    """After two MD scans it reports hardware trouble (status 55) once and stops streaming."""

    troubled = False

    def poll(self, now_ns: int) -> bytes:
        out = super().poll(now_ns)
        if out and self.scans_sent >= 2 and not self.troubled:
            self.troubled = True
            self._md = None
            return out + encode_status(b"MD0044072501000", "55")
        return out


async def test_md_error_status_mid_stream_faults_and_recovers() -> None:
    got = Collector()
    host = PtyHost(TroubledLaser(Recording()))
    async with host, LaserDriver(host.path, got, mode="MD", backoff_s=0.01):
        await got.until(lambda: LinkState.FAULTED in got.links() and len(got.scans) >= 4)
    fault = next(s for s in got.states if s.link == LinkState.FAULTED)
    assert fault.last_error == "MD failed with status '55': hardware trouble (laser, motor malfunction)"


class Mute:
    def receive(self, data: bytes) -> bytes:
        return b""

    def poll(self, now_ns: int) -> bytes:
        return b""


async def test_a_silent_port_is_reported_as_such() -> None:
    got = Collector()
    host = PtyHost(Mute())
    async with host, LaserDriver(host.path, got, reply_timeout_s=50 * MS, backoff_s=0.01):
        await got.until(lambda: LinkState.FAULTED in got.links())
    fault = next(s for s in got.states if s.link == LinkState.FAULTED)
    assert "no reply to QT" in (fault.last_error or "")


def test_scans_of_another_window_or_before_start_up_are_not_delivered() -> None:
    from drivers.laser.messages import ScanReply

    got = Collector()
    driver = LaserDriver("/dev/null", got, mode="GD", cluster=3)
    ours = ScanReply("GD", 44, 725, 3, 0, 5, np.zeros(228, dtype=np.uint32))
    driver._dispatch(ours)  # still connecting: a leftover from a previous client
    driver._link = LinkState.CONNECTED
    driver._dispatch(ScanReply("MD", 0, 768, 1, 0, 6, np.zeros(769, dtype=np.uint32)))
    driver._dispatch(ours)
    assert len(got.scans) == 1 and driver.stale_scans == 2


class Clumsy(Collector):
    def on_scan(self, scan: LaserScanMsg) -> None:
        super().on_scan(scan)
        raise RuntimeError("consumer bug")


async def test_a_failing_listener_does_not_take_the_link_down(caplog: pytest.LogCaptureFixture) -> None:
    got = Clumsy()
    host = PtyHost(LaserEmulator(Recording()))
    async with host, LaserDriver(host.path, got, mode="GD", poll_hz=50) as driver:
        await got.until(lambda: len(got.scans) >= 3)
        assert driver.state.link == LinkState.CONNECTED and driver.reconnects == 0
    assert driver.listener_errors >= 3
    assert "laser listener on_scan failed" in caplog.text
