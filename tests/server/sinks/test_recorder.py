"""MCAP recording: raw topics round-trip exactly; Foxglove schemas for viewing; bad input."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest
from mcap.reader import make_reader

from mapping.config import RobotConfig
from mapping.errors import LogFormatError
from mapping.logs import open_log
from mapping.logs.events import CompassEvent, EncoderEvent, ScanEvent
from mapping.logs.mcap_log import count_scans, read_events, read_metadata
from mapping.types import Pose2D
from server.sinks.recorder import Recorder, RecorderError


@dataclass(frozen=True)
class FakeScan:
    host_stamp_ns: int
    device_stamp_ms: int
    first_step: int
    last_step: int
    cluster: int
    ranges_mm: npt.NDArray[np.uint32]


@dataclass(frozen=True)
class FakeTelemetry:
    left_count: int
    right_count: int
    ir_counts: tuple[int, ...]
    gps: tuple[float, float] | None


@dataclass(frozen=True)
class DriveCommand:
    left_mps: float
    right_mps: float


@dataclass(frozen=True)
class FakeGrid:
    resolution_m: float
    origin_x_m: float
    origin_y_m: float
    width: int
    height: int
    cells: npt.NDArray[np.int8]

    def occupancy(self) -> npt.NDArray[np.int8]:
        return self.cells


class StepClock:
    def __init__(self) -> None:
        self.t = 1_000

    def __call__(self) -> int:
        return self.t  # never advances: the recorder must still keep log times increasing


def _scan(i: int) -> FakeScan:
    ranges = np.array([(i * 37 + k * 11) % 6000 for k in range(228)], dtype=np.uint32)
    ranges[5] = 0  # an error code survives
    return FakeScan(1_000_000 * i + 7, 123 + 100 * i, 44, 725, 3, ranges)


def test_raw_topics_round_trip_exactly_in_call_order(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    rec = Recorder(path, clock=StepClock())
    rec.record_encoders(1, 2, 3)  # before start: ignored
    rec.start()
    for i in range(5):
        rec.record_encoders(10 * i, 1000 * i - 5, -(2**31) + i)
        rec.record_compass(10 * i + 1, 0.1 * i, -0.02, 0.03)
        rec.record_scan(_scan(i))
        rec.record_telemetry(10 * i + 2, FakeTelemetry(i, -i, (1, 2, 3), None))
        rec.record_command(10 * i + 3, DriveCommand(0.3, -0.3))
        rec.record_pose(10 * i + 4, Pose2D(i, -i, 0.5))
    rec.stop()
    rec.record_encoders(99, 9, 9)  # after stop: ignored
    events = list(read_events(path))
    assert len(events) == 15
    kinds = [type(e) for e in events]
    assert kinds == [EncoderEvent, CompassEvent, ScanEvent] * 5
    for i in range(5):
        enc, comp, scan = events[3 * i : 3 * i + 3]
        assert isinstance(enc, EncoderEvent)
        assert isinstance(comp, CompassEvent)
        assert isinstance(scan, ScanEvent)
        assert (enc.sample.stamp_ns, enc.sample.left_count, enc.sample.right_count) == (
            10 * i,
            1000 * i - 5,
            -(2**31) + i,
        )
        assert (comp.sample.yaw_rad, comp.sample.pitch_rad, comp.sample.roll_rad) == (0.1 * i, -0.02, 0.03)
        assert scan.urg is not None
        assert scan.stamp_ns == 1_000_000 * i + 7
        assert np.array_equal(scan.urg.ranges_mm, _scan(i).ranges_mm)
        assert (scan.urg.first_step, scan.urg.cluster) == (44, 3)
        assert not scan.scan.valid[5]
    assert count_scans(path) == 5
    assert open_log(path).format == "mcap"


def test_file_carries_foxglove_schemas_and_json_side_channels(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    grid = FakeGrid(0.2, -4.0, -3.0, 4, 3, np.array([[-1, 0, 100, 50]] * 3, dtype=np.int8))
    with Recorder(path, grid_period_s=1.0, metadata={"robot_config": '{"pose_source": "fused"}'}) as rec:
        rec.record_scan(_scan(1))
        rec.record_pose(5, Pose2D(1.0, 2.0, math.pi / 2))
        assert rec.record_grid(1_000_000_000, grid)
        assert not rec.record_grid(1_500_000_000, grid)  # rate limited
        assert rec.record_grid(1_600_000_000, grid, force=True)
        rec.record_telemetry(7, FakeTelemetry(1, 2, (3,), (39.9, 116.3)))
        rec.record_command(8, DriveCommand(0.25, 0.2))
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        schema_of = {ch.topic: summary.schemas[ch.schema_id] for ch in summary.channels.values()}
        assert schema_of["/laser/scan"].name == "foxglove.LaserScan"
        assert schema_of["/laser/scan"].encoding == "protobuf"
        assert schema_of["/pose"].name == "foxglove.PoseInFrame"
        assert schema_of["/map"].name == "foxglove.Grid"
        assert schema_of["/tf"].name == "foxglove.FrameTransform"
        assert schema_of["/laser/raw"].encoding == "jsonschema"
        counts = summary.statistics.channel_message_counts if summary.statistics else {}
        by_topic = {ch.topic: counts.get(cid, 0) for cid, ch in summary.channels.items()}
        assert by_topic["/map"] == 2
        assert by_topic["/tf"] == 2  # map->base_link and base_link->laser
        bodies = {
            ch.topic: json.loads(msg.data)
            for _s, ch, msg in reader.iter_messages(topics=["/plc/telemetry", "/operator/commands"])
        }
    assert bodies["/plc/telemetry"] == {
        "stamp_ns": 7,
        "left_count": 1,
        "right_count": 2,
        "ir_counts": [3],
        "gps": [39.9, 116.3],
    }
    command = {"stamp_ns": 8, "type": "DriveCommand", "left_mps": 0.25, "right_mps": 0.2}
    assert bodies["/operator/commands"] == command
    assert read_metadata(path) == {"robot_config": '{"pose_source": "fused"}', "format_version": "1"}


def test_start_refuses_to_overwrite_or_write_into_a_missing_folder(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    path.write_bytes(b"keep me")
    with pytest.raises(RecorderError, match="already exists"):
        Recorder(path).start()
    assert path.read_bytes() == b"keep me"
    with pytest.raises(RecorderError, match="no such folder"):
        Recorder(tmp_path / "nope" / "run.mcap").start()


def test_reader_rejects_foreign_and_damaged_files(tmp_path: Path) -> None:
    foreign = tmp_path / "foreign.mcap"
    with Recorder(foreign) as rec:
        rec.record_pose(1, Pose2D(0.0, 0.0, 0.0))  # only derived topics
    with pytest.raises(LogFormatError, match="no raw amr-console topics"):
        list(read_events(foreign))
    good = tmp_path / "good.mcap"
    with Recorder(good) as rec:
        for i in range(50):
            rec.record_scan(_scan(i))
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(good.read_bytes()[: len(good.read_bytes()) // 2])
    with pytest.raises(LogFormatError):
        list(read_events(damaged))
    with pytest.raises(LogFormatError, match="cannot open"):
        list(read_events(tmp_path / "missing.mcap"))


def _replay_grid(path: Path, config: object) -> np.ndarray:
    """Rebuild the map from the recording's raw topics, the way replay does."""
    from mapping.mapper import Mapper
    from mapping.replay import preprocess_event

    assert isinstance(config, RobotConfig)
    mapper = Mapper(config)
    for event in read_events(path):
        if isinstance(event, ScanEvent):
            mapper.on_scan(preprocess_event(event, config.preprocess))
        elif isinstance(event, EncoderEvent):
            mapper.on_encoders(event.sample)
        elif isinstance(event, CompassEvent):
            mapper.on_compass(event.sample)
    return mapper.grid.logodds


@pytest.mark.parametrize(("source", "through_bytes"), [("odometry", False), ("fused", True)])
def test_sim_run_recorded_then_replayed_gives_the_same_map_cell_for_cell(
    tmp_path: Path, source: str, through_bytes: bool
) -> None:
    from mapping import mapfiles
    from mapping.config import robot_config_to_dict
    from mapping.replay import replay_log
    from sim.evaluate import robot_config_for, run_eval
    from sim.links import direct_links
    from sim.simulation import SimConfig

    config = SimConfig(seed=4)
    path = tmp_path / "sim.mcap"
    robot = robot_config_for(config, source)
    recorded = {"robot_config": json.dumps(robot_config_to_dict(robot))}
    with Recorder(path, metadata=recorded) as rec:

        def on_event(kind: str, sample: Any) -> None:
            if kind == "scan":
                rec.record_scan(sample)
            elif kind == "encoders":
                rec.record_encoders(sample.stamp_ns, sample.left_count, sample.right_count)
            else:
                rec.record_compass(sample.stamp_ns, sample.yaw_rad, sample.pitch_rad, sample.roll_rad)

        links = None if through_bytes else direct_links  # None: the emulators' bytes
        result, mappers = run_eval(
            config, sources=[source], map_source=source, max_sim_s=25.0, on_event=on_event, links=links
        )
    live = mappers[source].grid
    assert result.scans == 250 and count_scans(path) == 250
    assert (live.occupancy() > 50).sum() > 100  # a real map, not an empty one
    np.testing.assert_array_equal(_replay_grid(path, robot), live.logodds)
    # The CLI's replay pipeline writes the same map file the live grid gives.
    summary = replay_log(path, tmp_path / "replayed", config=robot, pose_source=source)
    assert summary.scans == 250
    mapfiles.save_pgm_yaml(live, tmp_path / "live.pgm")
    assert (tmp_path / "replayed" / "map.pgm").read_bytes() == (tmp_path / "live.pgm").read_bytes()
    # Without a config, replay uses the one stored in the recording: the same map again.
    replay_log(path, tmp_path / "replayed2", pose_source=source)
    assert (tmp_path / "replayed2" / "map.pgm").read_bytes() == (tmp_path / "live.pgm").read_bytes()


def test_camera_frames_go_to_their_own_compressed_image_channel(tmp_path: Path) -> None:
    path = tmp_path / "video.mcap"
    jpeg = b"\xff\xd8\xff\xe0fake-jpeg\xff\xd9"
    with Recorder(path) as rec:
        rec.record_image(1_500_000_123, jpeg, 2)
        rec.record_image(1_600_000_000, jpeg + b"x", 3)
    rec.record_image(1_700_000_000, jpeg, 1)  # after stop: ignored
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        schema_of = {ch.topic: summary.schemas[ch.schema_id] for ch in summary.channels.values()}
        assert schema_of["/camera/image"].name == "foxglove.CompressedImage"
        assert schema_of["/camera/image"].encoding == "protobuf"
        msgs = [m for _s, _c, m in reader.iter_messages(topics=["/camera/image"])]
    assert [m.log_time for m in msgs] == sorted(m.log_time for m in msgs) and len(msgs) == 2
    # Protobuf fields: data (2) and format (3) as length-delimited bytes, frame_id (4).
    first, second = (m.data for m in msgs)
    assert b"\x12" + bytes([len(jpeg)]) + jpeg in first and b"\x1a\x04jpeg" in first
    assert b"\x22\x07camera2" in first and b"\x22\x07camera3" in second
    assert jpeg + b"x" in second
