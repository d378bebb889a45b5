"""Recording control on the runtime: refusals with reasons, a real MCAP recording started and
stopped, and the published ``RecordingState`` following each step."""

from __future__ import annotations

import json
from pathlib import Path

from mcap.reader import make_reader

from mapping.config import RobotConfig, robot_config_to_dict
from mapping.mapper import Mapper
from server.control.runtime import RobotRuntime
from server.control.safety import SafetyConfig
from server.settings import InfraredSettings
from server.sinks.recorder import Recorder
from server.stream.hub import Hub
from server.stream.mapstream import MapStream


def _runtime() -> RobotRuntime:
    mapper = Mapper(RobotConfig())
    return RobotRuntime(mapper, Hub(MapStream(lambda: mapper.grid)), SafetyConfig(), InfraredSettings())


def test_recording_refusals_say_why(tmp_path: Path) -> None:
    rt = _runtime()
    assert rt.recording_action("stop") == "not recording"
    assert rt.recording_action("start") == "recording is not configured"  # no directory
    rt.recordings_dir = tmp_path
    assert rt.recording_action("start") == "recording is not configured"  # no recorder factory
    assert rt.recorder is None and not rt.recording.active


def test_a_recording_starts_stops_and_carries_the_robot_config(tmp_path: Path) -> None:
    rt = _runtime()
    rt.recordings_dir = tmp_path / "runs"
    rt.recorder_factory = Recorder
    assert rt.recording_action("start") is None
    assert rt.recording.active and rt.recorder is not None
    path = Path(rt.recorder.path)
    assert rt.recording_action("start") == f"already recording to {path}"
    assert rt.recording_action("stop") is None
    assert not rt.recording.active and rt.recording.path == str(path) and rt.recorder is None
    with path.open("rb") as f:
        metadata = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    config = json.loads(next(iter(metadata.values()))["robot_config"])
    assert config == json.loads(json.dumps(robot_config_to_dict(rt.mapper.config)))
