"""Log readers on committed fixtures and tiny logs written here; bad input gives clear errors."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mapping.logs import (
    EncoderEvent,
    LogFormatError,
    OdometryEvent,
    ScanEvent,
    detect_format,
    open_log,
)
from mapping.logs.breezyslam import read_breezyslam
from mapping.logs.events import ns_to_seconds_text, seconds_text_to_ns
from mapping.types import Pose2D
from tests.util import FIXTURES

EXP2_HEAD = FIXTURES / "exp2_head.dat"


# --- BreezySLAM .dat -----------------------------------------------------------------


def test_breezyslam_records_match_the_tokens() -> None:
    records = list(read_breezyslam(EXP2_HEAD))
    lines = EXP2_HEAD.read_text().splitlines()
    assert len(records) == len(lines) == 60
    first = lines[0].split()
    r = records[0]
    assert r.stamp_ns == int(first[0]) * 1000
    assert (r.left_count, r.right_count) == (int(first[2]), int(first[3]))
    assert r.ranges_mm.dtype == np.uint32 and r.ranges_mm.shape == (682,)
    assert r.ranges_mm.tolist() == [int(t) for t in first[24:706]]
    stamps = [rec.stamp_ns for rec in records]
    assert stamps == sorted(stamps)


def test_breezyslam_events_alternate_encoders_and_urg_scans() -> None:
    log = open_log(EXP2_HEAD)
    assert log.format == "breezyslam" and log.scan_count() == 60
    events = list(log.events())
    assert len(events) == 120
    enc, scan = events[0], events[1]
    assert isinstance(enc, EncoderEvent) and isinstance(scan, ScanEvent)
    assert enc.stamp_ns == scan.stamp_ns
    assert scan.urg is not None and (scan.urg.first_step, scan.urg.cluster) == (44, 1)
    step = 2 * math.pi / 1024
    assert scan.scan.angles_rad[0] == pytest.approx((44 - 384) * step)
    assert scan.scan.angles_rad[-1] == pytest.approx((725 - 384) * step)
    # Values below 20 mm are error codes: not valid distances.
    raw = scan.urg.ranges_mm
    assert np.array_equal(scan.scan.valid, raw >= 20)
    assert np.allclose(scan.scan.ranges_m[scan.scan.valid], raw[raw >= 20] / 1000.0)


def test_truncated_breezyslam_log_names_the_line(tmp_path: Path) -> None:
    data = EXP2_HEAD.read_bytes()
    cut = tmp_path / "cut.dat"
    cut.write_bytes(data[: len(data) - 500])  # the last line loses its tail
    with pytest.raises(LogFormatError, match=r"cut\.dat:60: expected 707 tokens"):
        list(read_breezyslam(cut))


@pytest.mark.parametrize(
    ("bad", "message"),
    [
        (lambda t: [*t[:5], "x", *t[6:]], None),  # token 5 is unused: not an error
        (lambda t: ["12a", *t[1:]], "not an integer"),
        (lambda t: [*t[:30], "-5", *t[31:]], "range outside"),
        (lambda t: [*t[:30], "9999999", *t[31:]], "range outside"),
    ],
)
def test_garbage_in_a_line_is_reported_with_its_line(tmp_path: Path, bad: Any, message: str | None) -> None:
    lines = EXP2_HEAD.read_text().splitlines()
    lines[3] = " ".join(bad(lines[3].split()))
    path = tmp_path / "g.dat"
    path.write_text("\n".join(lines) + "\n")
    if message is None:
        assert len(list(read_breezyslam(path))) == 60
    else:
        with pytest.raises(LogFormatError, match=rf"g\.dat:4: .*{message}"):
            list(read_breezyslam(path))


def test_backwards_timestamps_are_an_error(tmp_path: Path) -> None:
    lines = EXP2_HEAD.read_text().splitlines()
    lines[1], lines[2] = lines[2], lines[1]
    path = tmp_path / "b.dat"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(LogFormatError, match=r"b\.dat:3: timestamp goes backwards"):
        list(read_breezyslam(path))


@settings(deadline=None)
@given(junk=st.binary(max_size=3000))
def test_random_bytes_never_crash_the_breezyslam_reader(tmp_path_factory: Any, junk: bytes) -> None:
    path = tmp_path_factory.mktemp("junk") / "j.dat"
    path.write_bytes(junk)
    try:
        list(read_breezyslam(path))
    except LogFormatError as exc:
        assert "j.dat:" in str(exc)


# --- CARMEN .clf ---------------------------------------------------------------------

CLF = """# a tiny hand-written CARMEN log
PARAM robot_front_laser_max 50.0 nohost 0.0
ODOM 1.0 2.0 0.5 0.1 0.0 0.0 100.250000 host 100.25
FLASER 5 1.0 2.0 81.9 3.5 0.0 1.1 2.1 0.6 1.0 2.0 0.5 100.500001 host 100.5
ODOM 1.5 2.5 0.7 0.1 0.0 0.0 100.750000 host 100.75
ROBOTLASER1 0 -1.5 3.0 1.0 40.0 0.01 0 4 1.0 1.5 45.0 2.0 0 \
0.1 0.2 0.3 1.6 2.6 0.8 0.0 0.0 0.5 0.5 0.0 101.000000 host 101.0
"""


def test_carmen_reader_yields_odometry_and_scans(tmp_path: Path) -> None:
    path = tmp_path / "tiny.clf"
    path.write_text(CLF)
    log = open_log(path)
    assert log.format == "carmen" and log.scan_count() == 2
    events = list(log.events())
    kinds = [type(e).__name__ for e in events]
    assert kinds == [
        "OdometryEvent",
        "OdometryEvent",
        "ScanEvent",
        "OdometryEvent",
        "OdometryEvent",
        "ScanEvent",
    ]
    odom = events[0]
    assert isinstance(odom, OdometryEvent)
    assert odom.sample.stamp_ns == 100_250_000_000 and odom.sample.pose == Pose2D(1.0, 2.0, 0.5)
    flaser = events[2]
    assert isinstance(flaser, ScanEvent) and flaser.stamp_ns == 100_500_001_000
    assert flaser.scan.angles_rad.tolist() == pytest.approx(
        np.linspace(-math.pi / 2, math.pi / 2, 5).tolist()
    )
    assert flaser.scan.valid.tolist() == [True, True, False, True, False]  # 81.9 >= 80 and 0.0: no return
    assert events[1] == OdometryEvent(type(odom.sample)(100_500_001_000, Pose2D(1.0, 2.0, 0.5)))
    robot = events[5]
    assert isinstance(robot, ScanEvent)
    assert robot.scan.angles_rad.tolist() == pytest.approx([-1.5, -0.5, 0.5, 1.5])
    assert robot.scan.max_range_m == 40.0 and robot.scan.valid.tolist() == [True, True, False, True]
    assert isinstance(events[4], OdometryEvent) and events[4].sample.pose == Pose2D(1.6, 2.6, 0.8)


@pytest.mark.parametrize(
    ("line", "message"),
    [
        ("FLASER 5 1.0 2.0 3.0 0 0 0 0 0 0 0 1.0 h 1.0", "FLASER with 5 readings needs 16 fields"),
        ("FLASER x 1.0", "reading count 'x' is not an integer"),
        ("FLASER 1 abc 0 0 0 0 0 0 1.0 h 1.0", "the ranges holds a non-number"),
        ("ODOM 1 2 3 0 0 0 nan h 1", "bad ipc_timestamp"),
        ("ODOM 1 2", "ODOM needs 10 fields"),
        ("ROBOTLASER1 0 0 3 1 40 0 0 9 1.0", "ends inside its 9 readings"),
        ("\x00\x01garbage here", "not a CARMEN message"),
    ],
)
def test_malformed_carmen_lines_name_file_and_line(tmp_path: Path, line: str, message: str) -> None:
    path = tmp_path / "bad.clf"
    path.write_text(CLF + line + "\n")
    with pytest.raises(LogFormatError, match=rf"bad\.clf:7: .*{message}"):
        list(open_log(path).events())


# --- ROS bags ------------------------------------------------------------------------


def write_bag(path: Path, ranges: tuple[float, ...] = (1.0, 81.8, 2.5)) -> None:
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    t = ts.types
    with Writer(path) as writer:
        scan_conn = writer.add_connection("/scan", "sensor_msgs/msg/LaserScan", typestore=ts)
        odom_conn = writer.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=ts)
        for i in range(4):
            sec, nsec = 1000 + i, 250_000_000
            stamp = t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec)
            yaw = 0.1 * i
            odom = t["nav_msgs/msg/Odometry"](
                header=t["std_msgs/msg/Header"](seq=i, stamp=stamp, frame_id="odom"),
                child_frame_id="base_link",
                pose=t["geometry_msgs/msg/PoseWithCovariance"](
                    pose=t["geometry_msgs/msg/Pose"](
                        position=t["geometry_msgs/msg/Point"](x=float(i), y=-float(i), z=0.0),
                        orientation=t["geometry_msgs/msg/Quaternion"](
                            x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)
                        ),
                    ),
                    covariance=np.zeros(36),
                ),
                twist=t["geometry_msgs/msg/TwistWithCovariance"](
                    twist=t["geometry_msgs/msg/Twist"](
                        linear=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                        angular=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                    ),
                    covariance=np.zeros(36),
                ),
            )
            writer.write(odom_conn, sec * 10**9 + nsec, ts.serialize_ros1(odom, odom.__msgtype__))
            scan_stamp = t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec + 1000)
            scan = t["sensor_msgs/msg/LaserScan"](
                header=t["std_msgs/msg/Header"](seq=i, stamp=scan_stamp, frame_id="laser"),
                angle_min=-math.pi / 2,
                angle_max=math.pi / 2,
                angle_increment=math.pi / (len(ranges) - 1),
                time_increment=0.0,
                scan_time=0.0,
                range_min=0.1,
                range_max=80.0,
                ranges=np.array(ranges, dtype=np.float32),
                intensities=np.array([], dtype=np.float32),
            )
            writer.write(scan_conn, sec * 10**9 + nsec + 1000, ts.serialize_ros1(scan, scan.__msgtype__))


def test_rosbag_reader_yields_scans_and_odometry(tmp_path: Path) -> None:
    path = tmp_path / "tiny.bag"
    write_bag(path)
    log = open_log(path)
    assert log.format == "rosbag" and log.scan_count() == 4
    events = list(log.events())
    assert [type(e).__name__ for e in events] == ["OdometryEvent", "ScanEvent"] * 4
    odom = events[2]
    assert isinstance(odom, OdometryEvent) and odom.stamp_ns == 1001_250_000_000
    assert odom.sample.pose.x_m == 1.0 and odom.sample.pose.y_m == -1.0
    assert odom.sample.pose.theta_rad == pytest.approx(0.1)
    scan = events[3]
    assert isinstance(scan, ScanEvent) and scan.stamp_ns == 1001_250_001_000
    assert scan.scan.angles_rad.tolist() == pytest.approx([-math.pi / 2, 0.0, math.pi / 2])
    assert scan.scan.valid.tolist() == [True, False, True]  # 81.8 m >= range_max: no return
    assert scan.scan.max_range_m == 80.0


@pytest.mark.parametrize(
    "content", [b"#ROSBAG V2.0\n" + b"\x00garbage" * 40, b"#ROSBAG V2.0\n", b"not a bag at all\n"]
)
def test_unreadable_bag_is_a_clear_error(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / "broken.bag"
    path.write_bytes(content)
    with pytest.raises(LogFormatError, match=r"broken\.bag: cannot read ROS bag"):
        list(open_log(path).events())


def test_truncated_bag_is_a_clear_error(tmp_path: Path) -> None:
    good = tmp_path / "good.bag"
    write_bag(good)
    cut = tmp_path / "cut.bag"
    cut.write_bytes(good.read_bytes()[:-300])
    with pytest.raises(LogFormatError, match=r"cut\.bag"):
        list(open_log(cut).events())


# --- detection and stamps ------------------------------------------------------------


def test_detection_rejects_unknown_and_empty_files(tmp_path: Path) -> None:
    (tmp_path / "x.txt").write_text("hello world\n")
    with pytest.raises(LogFormatError, match="unrecognised log format"):
        detect_format(tmp_path / "x.txt")
    (tmp_path / "e.dat").write_bytes(b"")
    with pytest.raises(LogFormatError, match="empty"):
        detect_format(tmp_path / "e.dat")
    with pytest.raises(LogFormatError, match="cannot open"):
        detect_format(tmp_path / "missing.dat")


@settings(deadline=None)
@given(st.integers(-(10**19), 10**19))
def test_seconds_text_round_trips_exactly(stamp_ns: int) -> None:
    assert seconds_text_to_ns(ns_to_seconds_text(stamp_ns)) == stamp_ns


def test_seconds_text_examples() -> None:
    assert seconds_text_to_ns("976052905.167303") == 976052905_167303000
    assert seconds_text_to_ns("1211.5") == 1211_500_000_000
    assert seconds_text_to_ns("3") == 3_000_000_000
    assert seconds_text_to_ns("0.0000000015") == 2
    assert seconds_text_to_ns("1e3") == 1000_000_000_000
    with pytest.raises(ValueError):
        seconds_text_to_ns("abc")


@settings(deadline=None)
@given(
    lines=st.lists(
        st.one_of(
            st.text(alphabet="FLASEROMDB0123456789.- e\t", max_size=80),
            st.builds(
                lambda n, rest: f"FLASER {n} {rest}",
                st.integers(-3, 12),
                st.text(" 0123456789.", max_size=60),
            ),
            st.builds(lambda rest: f"ODOM {rest}", st.text(" 0123456789.-", max_size=60)),
        ),
        max_size=8,
    )
)
def test_random_carmen_lines_give_events_or_a_located_error(tmp_path_factory: Any, lines: list[str]) -> None:
    path = tmp_path_factory.mktemp("clf") / "r.clf"
    path.write_text(CLF + "\n".join(lines) + "\n")
    try:
        events = list(open_log(path).events())
    except LogFormatError as exc:
        assert "r.clf:" in str(exc)
    else:
        assert sum(isinstance(e, ScanEvent) for e in events) >= 2


# --- the real logs (skipped without ../shared/data) -----------------------------------


@pytest.mark.data
def test_real_exp2_has_641_scans_over_63_s(shared_data: Path) -> None:
    records = list(read_breezyslam(shared_data / "breezyslam-mines" / "exp2.dat"))
    assert len(records) == 641
    assert (records[-1].stamp_ns - records[0].stamp_ns) / 1e9 == pytest.approx(63.2, abs=0.05)


@pytest.mark.data
def test_real_fr079_bag_counts_and_relation_stamps_match_scans_exactly(shared_data: Path) -> None:
    from mapping.evaluate import read_relations

    folder = shared_data / "freiburg-slam-benchmark"
    scans: set[int] = set()
    odometry = 0
    for event in open_log(folder / "fr079.sort.bag").events():
        if isinstance(event, ScanEvent):
            scans.add(event.stamp_ns)
            assert event.scan.angles_rad.shape == (360,)
        elif isinstance(event, OdometryEvent):
            odometry += 1
    assert (len(scans), odometry) == (4934, 8951)
    relations = read_relations(folder / "fr079.relations")
    assert len(relations) == 1685
    # Every relation endpoint is a scan stamp, to the nanosecond.
    assert all(r.t1_ns in scans and r.t2_ns in scans for r in relations)


def test_ros2_bag_folder_is_read_too(tmp_path: Path) -> None:
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    t = ts.types
    folder = tmp_path / "run_ros2"
    with Writer(folder, version=8) as writer:
        conn = writer.add_connection("/scan", "sensor_msgs/msg/LaserScan", typestore=ts)
        scan = t["sensor_msgs/msg/LaserScan"](
            header=t["std_msgs/msg/Header"](
                stamp=t["builtin_interfaces/msg/Time"](sec=7, nanosec=5), frame_id="l"
            ),
            angle_min=0.0,
            angle_max=0.2,
            angle_increment=0.1,
            time_increment=0.0,
            scan_time=0.0,
            range_min=0.05,
            range_max=30.0,
            ranges=np.array([1.0, 0.01, 3.0], dtype=np.float32),
            intensities=np.array([], dtype=np.float32),
        )
        writer.write(conn, 7_000_000_005, ts.serialize_cdr(scan, scan.__msgtype__))
    log = open_log(folder)
    assert log.format == "rosbag"
    (event,) = list(log.events())
    assert isinstance(event, ScanEvent) and event.stamp_ns == 7_000_000_005
    assert event.scan.valid.tolist() == [True, False, True]  # 0.01 m is below range_min
    (tmp_path / "plain").mkdir()
    with pytest.raises(LogFormatError, match="not a ROS 2 bag"):
        open_log(tmp_path / "plain")


@pytest.fixture(scope="module")
def good_bag_bytes(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    path = tmp_path_factory.mktemp("goodbag") / "good.bag"
    write_bag(path)
    return path.read_bytes()


@settings(deadline=None, max_examples=60)
@given(data=st.data())
def test_corrupted_bags_give_events_or_a_clear_error(
    tmp_path_factory: Any, good_bag_bytes: bytes, data: st.DataObject
) -> None:
    folder = tmp_path_factory.mktemp("bag")
    raw = bytearray(good_bag_bytes)
    for _ in range(data.draw(st.integers(1, 8))):
        raw[data.draw(st.integers(0, len(raw) - 1))] = data.draw(st.integers(0, 255))
    if data.draw(st.booleans()):
        raw = raw[: data.draw(st.integers(0, len(raw)))]
    bad = folder / "bad.bag"
    bad.write_bytes(bytes(raw))
    try:
        events = list(open_log(bad).events())
    except LogFormatError as exc:
        assert "bad.bag" in str(exc)
    else:
        assert all(isinstance(e, ScanEvent | OdometryEvent) for e in events)
