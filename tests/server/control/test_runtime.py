"""``server/control/runtime.py``: driver callbacks never raise into the drivers."""

from __future__ import annotations

from mapping.config import RobotConfig
from mapping.mapper import Mapper
from server.control.runtime import RobotRuntime
from server.control.safety import SafetyConfig
from server.settings import InfraredSettings
from server.stream.hub import Hub
from server.stream.mapstream import MapStream


def test_driver_callbacks_never_raise_into_the_driver() -> None:
    mapper = Mapper(RobotConfig())
    rt = RobotRuntime(mapper, Hub(MapStream(lambda: mapper.grid)), SafetyConfig(), InfraredSettings())
    rt.on_scan(object())  # no fields at all: a bug upstream, not a crash of the laser driver
    rt.on_telemetry(None)
    assert rt.callback_errors == 2
