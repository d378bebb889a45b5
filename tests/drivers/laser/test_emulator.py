"""The URG-04LX emulator answers every command as the device does (sans-I/O, fake clock)."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import pytest

from drivers.laser.codec import ScipParser
from drivers.laser.emulator import LaserEmulator, cluster_values
from drivers.laser.messages import (
    ScanReply,
    ScipReply,
    SensorParams,
    SensorStatus,
    StatusReply,
    TimeReply,
    VersionInfo,
)
from drivers.laser.scenes import STEPS, BoxScene, LogReplay, read_mines_log
from tests.util import FIXTURES


class Clock:
    def __init__(self) -> None:
        self.now_ns = 1_000_000_000

    def __call__(self) -> int:
        return self.now_ns


class Ramp:
    """Step i reads 1000 + i, plus 1 mm per 100 ms of time."""

    def ranges_mm(self, now_ns: int) -> npt.NDArray[np.uint32]:
        return (1000 + np.arange(STEPS) + now_ns // 100_000_000).astype(np.uint32)


def make(**kw: object) -> tuple[LaserEmulator, Clock, ScipParser]:
    clock = Clock()
    return LaserEmulator(Ramp(), clock=clock, **kw), clock, ScipParser()  # type: ignore[arg-type]


def ask(emu: LaserEmulator, parser: ScipParser, line: bytes) -> list[ScipReply]:
    return parser.feed(emu.receive(line))


def status(emu: LaserEmulator, parser: ScipParser, line: bytes) -> str:
    (reply,) = ask(emu, parser, line)
    assert isinstance(reply, StatusReply), reply
    return reply.status


def test_identity_commands() -> None:
    emu, _, p = make(serial="H1234567")
    (vv,) = ask(emu, p, b"VV\n")
    assert isinstance(vv, VersionInfo) and vv.protocol == "SCIP 2.0" and vv.serial == "H1234567"
    (pp,) = ask(emu, p, b"PP\n")
    assert pp == SensorParams("URG-04LX(Hokuyo Automatic Co.,Ltd.)", 20, 5600, 1024, 44, 725, 384, 600)
    (ii,) = ask(emu, p, b"II\n")
    assert isinstance(ii, SensorStatus) and ii.laser == "OFF" and ii.bit_rate == "19200[bps]"
    assert p.checksum_errors == p.resyncs == 0


def test_laser_on_off_and_gd() -> None:
    emu, clock, p = make()
    assert status(emu, p, b"GD0044072501\n") == "10"  # laser off
    assert status(emu, p, b"BM\n") == "00"
    assert status(emu, p, b"BM\n") == "02"
    (scan,) = ask(emu, p, b"GD0044072501\n")
    assert isinstance(scan, ScanReply) and scan.ranges_mm.size == 682
    assert scan.ranges_mm[0] == 1000 + 44 + clock.now_ns // 100_000_000
    (scan3,) = ask(emu, p, b"GD0044072503\n")
    assert isinstance(scan3, ScanReply) and scan3.ranges_mm.size == 228
    (gs,) = ask(emu, p, b"GS0000076800\n")
    assert isinstance(gs, ScanReply) and gs.ranges_mm.size == 769 and gs.command == "GS"
    assert status(emu, p, b"QT\n") == "00"
    assert status(emu, p, b"GD0044072501\n") == "10"


@pytest.mark.parametrize(
    ("line", "code"),
    [
        (b"GDx044072501\n", "01"),
        (b"GD0044x72501\n", "02"),
        (b"GD004407250x\n", "03"),
        (b"GD0044076901\n", "04"),
        (b"GD0100005001\n", "05"),
        (b"GD00440725\n", "0C"),
        (b"GD004407250101\n", "0F"),
        (b"MD0044072501x00\n", "06"),
        (b"MD00440725010x0\n", "07"),
        (b"MD0044072501\n", "0C"),
        (b"XX\n", "0E"),
        (b"ME0044072501000\n", "0E"),
        (b"BM;" + b"a" * 17 + b"\n", "0G"),
        (b"BM;a#b\n", "0H"),
    ],
)
def test_parameter_errors(line: bytes, code: str) -> None:
    emu, _, p = make()
    emu.receive(b"BM\n")
    assert status(emu, p, line) == code


def test_md_continuous_scans_on_the_motor_clock() -> None:
    emu, clock, p = make()
    (ack,) = ask(emu, p, b"MD0044072503000;run1\n")
    assert ack == StatusReply("MD0044072503000", "00", "run1") and emu.laser_on
    assert emu.poll(clock.now_ns) == b""
    deadline = emu.next_deadline_ns()
    assert deadline is not None and deadline > clock.now_ns
    stamps = []
    for _ in range(4):
        clock.now_ns = emu.next_deadline_ns() or 0
        (scan,) = p.feed(emu.poll(clock.now_ns))
        assert isinstance(scan, ScanReply) and scan.remaining == 0 and scan.tag == "run1"
        assert scan.ranges_mm.size == 228
        stamps.append(scan.timestamp_ms)
    assert np.diff(stamps).tolist() == [100, 100, 100]
    assert status(emu, p, b"QT\n") == "00"
    assert emu.next_deadline_ns() is None and not emu.laser_on


def test_md_count_interval_and_remaining() -> None:
    emu, clock, p = make()
    ask(emu, p, b"MS0044072501102\n")  # 2 scans, skip 1 between
    got: list[ScanReply] = []
    for _ in range(6):
        clock.now_ns += 100_000_000
        got += [r for r in p.feed(emu.poll(clock.now_ns)) if isinstance(r, ScanReply)]
    assert [s.remaining for s in got] == [1, 0]
    assert got[1].timestamp_ms - got[0].timestamp_ms == 200
    assert not emu.laser_on and emu.next_deadline_ns() is None


def test_md_catches_up_a_few_late_scans() -> None:
    emu, clock, p = make()
    ask(emu, p, b"MD0044072501000\n")
    clock.now_ns += 350_000_000
    scans = p.feed(emu.poll(clock.now_ns))
    assert len(scans) == 3 and [s.timestamp_ms for s in scans] == sorted(s.timestamp_ms for s in scans)  # type: ignore[union-attr]


def test_time_adjust_mode() -> None:
    emu, clock, p = make(timer_start_ms=5)
    assert status(emu, p, b"TM1\n") == "04"
    assert status(emu, p, b"TM2\n") == "03"
    assert status(emu, p, b"TM0\n") == "00"
    assert status(emu, p, b"TM0\n") == "02"
    assert status(emu, p, b"BM\n") == "0E"  # nothing else is accepted in adjust mode
    clock.now_ns += 1_234_000_000
    (t,) = ask(emu, p, b"TM1\n")
    assert t == TimeReply(5 + 1234)
    assert status(emu, p, b"TM9\n") == "01"
    assert status(emu, p, b"TM2\n") == "00"
    assert status(emu, p, b"BM\n") == "00"


def test_bit_rate_speed_and_sensitivity() -> None:
    emu, _, p = make()
    assert status(emu, p, b"SS019200\n") == "03"
    assert status(emu, p, b"SS115200\n") == "00" and emu.baud == 115200
    assert status(emu, p, b"SS038400\n") == "04"
    assert status(emu, p, b"SS012345\n") == "02"
    assert status(emu, p, b"SSabcdef\n") == "01"
    assert status(emu, p, b"CR00\n") == "03"  # as the real recording answers
    assert status(emu, p, b"CR05\n") == "00"
    assert status(emu, p, b"CR11\n") == "02"
    assert status(emu, p, b"CR99\n") == "00" and emu.motor_level == 0
    assert status(emu, p, b"HS1\n") == "00"
    assert status(emu, p, b"HS1\n") == "02"
    assert status(emu, p, b"HS7\n") == "01"


def test_reset_restores_defaults_and_timer() -> None:
    emu, clock, p = make()
    ask(emu, p, b"BM\n")
    ask(emu, p, b"SS115200\n")
    clock.now_ns += 5_000_000_000
    assert emu.timer_ms() == 5000
    # RS followed by more commands in the same chunk: the queued ones still run
    replies = ask(emu, p, b"RS\nII\n")
    assert replies[0] == StatusReply("RS", "00")
    assert isinstance(replies[1], SensorStatus) and replies[1].laser == "OFF"
    assert replies[1].bit_rate == "19200[bps]" and replies[1].time_ms == 0


def test_terminators_and_bare_lf() -> None:
    emu, _, _p = make()
    assert emu.receive(b"\n") == b"" and emu.receive(b"\r\n") == b""
    assert emu.receive(b"QT\r\n") == b"QT\n00P\n\n"
    assert emu.receive(b"QT\r") == b"QT\n00P\n\n"
    assert emu.receive(b"Q") == b"" and emu.receive(b"T\n") == b"QT\n00P\n\n"
    assert emu.receive(b"x" * 500) == b""  # an endless line is bounded
    assert emu.pending_input_bytes <= 64


def test_scip1_boot_needs_the_switch() -> None:
    emu, _, p = make(boot_scip1=True)
    assert status(emu, p, b"QT\n") == "E"
    assert status(emu, p, b"SCIP2.0\n") == "0"
    assert status(emu, p, b"QT\n") == "00"
    assert status(emu, p, b"SCIP2.0\n") == "0"  # already in 2.0: a no-op success
    emu.reset()  # power cycle
    assert status(emu, p, b"VV\n") == "E"


def test_urg_library_and_hokuyo_node_startups() -> None:
    emu, _, p = make()
    # urg_library: bare LF, QT, PP, VV x3, II x2, MD...01000, QT
    out = emu.receive(b"\n") + emu.receive(b"QT\n")
    assert out == b"QT\n00P\n\n"
    kinds = [type(r).__name__ for r in p.feed(emu.receive(b"PP\nVV\nVV\nVV\nII\nII\n"))]
    assert kinds == ["SensorParams"] + ["VersionInfo"] * 3 + ["SensorStatus"] * 2
    # hokuyo_node: TM2 (error ignored), RS, RS, PP, VV, II
    assert status(emu, p, b"TM2\n") == "03"
    assert [r.status for r in p.feed(emu.receive(b"RS\nRS\n"))] == ["00", "00"]  # type: ignore[union-attr]


def test_cluster_minimum_excludes_errors() -> None:
    r = np.zeros(STEPS, dtype=np.uint32)
    r[0:6] = [30, 31, 32, 33, 32, 31]
    assert cluster_values(r, 0, 5, 2).tolist() == [30, 32, 31]
    r[0:6] = [7, 31, 0, 0, 25, 19]
    assert cluster_values(r, 0, 5, 2).tolist() == [31, 0, 25]
    assert cluster_values(r, 0, 4, 2).tolist() == [31, 0, 25]  # last group partial
    assert cluster_values(r, 0, 5, 0).tolist() == [7, 31, 0, 0, 25, 19]


def test_gs_cannot_carry_long_ranges() -> None:
    class Far:
        def ranges_mm(self, now_ns: int) -> npt.NDArray[np.uint32]:
            return np.full(STEPS, 5000, dtype=np.uint32)

    emu = LaserEmulator(Far())
    p = ScipParser()
    emu.receive(b"BM\n")
    (gs,) = p.feed(emu.receive(b"GS0044004601\n"))
    (gd,) = p.feed(emu.receive(b"GD0044004601\n"))
    assert gs.ranges_mm.tolist() == [0, 0, 0]  # type: ignore[union-attr]
    assert gd.ranges_mm.tolist() == [5000] * 3  # type: ignore[union-attr]


def test_timer_wraps_at_24_bits() -> None:
    emu, clock, p = make(timer_start_ms=(1 << 24) - 150)
    ask(emu, p, b"MD0044072501000\n")
    stamps = []
    for _ in range(3):
        clock.now_ns = emu.next_deadline_ns() or 0
        (scan,) = p.feed(emu.poll(clock.now_ns))
        stamps.append(scan.timestamp_ms)  # type: ignore[union-attr]
    assert stamps[0] > stamps[1] or stamps[1] > stamps[2]
    assert all(0 <= s < 1 << 24 for s in stamps)


def test_box_scene_geometry() -> None:
    r = BoxScene(width_m=6.0, depth_m=4.0, x_m=2.0, y_m=1.5).ranges_mm(0)
    assert r.shape == (STEPS,)
    assert r[384] == 4000  # straight ahead to the +x wall
    assert r[384 + 256] == 2500  # 90 deg left to the +y wall
    assert r[384 - 256] == 1500  # 90 deg right
    assert r[0] == 0 and r[768] == 0  # outside the detection range
    with pytest.raises(ValueError, match="inside"):
        BoxScene(x_m=9.0)


def test_log_replay_follows_the_log() -> None:
    path = FIXTURES / "exp2_head.dat"
    stamps_us, scans = read_mines_log(path)
    replay = LogReplay(path)
    assert len(replay) == len(stamps_us) > 10
    first = replay.ranges_mm(10**9)
    assert np.array_equal(first, scans[0]) and first[:44].max() == 0
    later = replay.ranges_mm(10**9 + int(stamps_us[5] - stamps_us[0]) * 1000)
    assert np.array_equal(later, scans[5])


def test_log_replay_rejects_a_bad_file(tmp_path: pytest.TempPathFactory) -> None:
    bad = tmp_path / "bad.dat"  # type: ignore[operator]
    bad.write_text("1 2 3\n")
    with pytest.raises(ValueError, match="tokens"):
        read_mines_log(bad)
