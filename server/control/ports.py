"""What the robot runtime uses of its collaborators, as Protocols.

The runtime (``server.control.runtime``) drives the PLC and feeds the output sinks through
these interfaces only, so ``server/control/`` imports nothing from ``server/sinks/``: the app
factory (``server.app``) plugs the real recorder, 3D view, Foxglove bridge, video service and
simulated robot in.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

import numpy as np
import numpy.typing as npt

from drivers.laser.messages import LaserScanMsg
from drivers.plc.messages import PlcCommands
from mapping.grid import OccupancyGrid
from mapping.types import Pose2D
from server.maps.frame import MapFrame
from server.stream.hub import ClientChannel

if TYPE_CHECKING:
    from collections import deque

    from drivers.plc.emulator import PlcEmulator
    from sim.simulation import Simulation


class PlcOutput(Protocol):
    """The command side of ``drivers.plc.driver.PlcDriver`` the runtime uses."""

    def set_tracks(self, left_mps: float, right_mps: float) -> None: ...

    def set_heartbeat(self, running: bool) -> None: ...

    def set_enabled(self, enabled: bool) -> None: ...

    def set_arms(
        self,
        front_target_rad: float | None,
        rear_target_rad: float | None,
        front_jog: int = 0,
        rear_jog: int = 0,
    ) -> None: ...

    def set_camera(self, n: int) -> None: ...


class RecorderSink(Protocol):
    """What the runtime uses of ``server.sinks.recorder.Recorder`` while recording."""

    @property
    def path(self) -> Path: ...

    def record_scan(self, scan: LaserScanMsg) -> None: ...

    def record_encoders(self, stamp_ns: int, left_count: int, right_count: int) -> None: ...

    def record_compass(self, stamp_ns: int, yaw_rad: float, pitch_rad: float, roll_rad: float) -> None: ...

    def record_telemetry(self, stamp_ns: int, telemetry: object) -> None: ...

    def record_command(self, stamp_ns: int, command: object) -> None: ...

    def record_pose(self, stamp_ns: int, pose: Pose2D) -> None: ...

    def record_grid(self, stamp_ns: int, grid: OccupancyGrid, *, force: bool = False) -> bool: ...

    def stop(self) -> None: ...


class RecorderFactory(Protocol):
    """Makes a recorder for one file (``server.sinks.recorder.Recorder``)."""

    def __call__(
        self, path: Path, *, laser_mount: Pose2D, metadata: Mapping[str, str]
    ) -> StartableRecorder: ...


class StartableRecorder(RecorderSink, Protocol):
    """A recorder before ``start()``."""

    def start(self) -> None: ...


class View3D(Protocol):
    """What the runtime uses of ``server.sinks.viz3d.Viz3D`` (the 3D view)."""

    def update_pose(self, pose: Pose2D) -> None: ...

    def update_scan(self, points_robot_xy: npt.NDArray[np.float32]) -> None: ...

    def update_map(self, frame: MapFrame) -> None: ...


class FoxgloveSink(Protocol):
    """What the runtime uses of ``server.sinks.foxglove_bridge.FoxgloveBridge``."""

    def publish_scan(self, scan: LaserScanMsg) -> None: ...

    def publish_pose(self, stamp_ns: int, pose: Pose2D) -> None: ...

    def publish_grid(self, stamp_ns: int, grid: OccupancyGrid, *, force: bool = False) -> bool: ...


class VideoSelect(Protocol):
    """What the runtime and the commands use of ``server.video.service.VideoService``."""

    def select(self, camera: int) -> None: ...

    def offer(self, ch: ClientChannel, sdp: str) -> str | None: ...

    def set_fallback(self, ch: ClientChannel, on: bool) -> None: ...

    def ack(self, client_id: str, seq: int) -> None: ...

    def stop_client(self, client_id: str) -> None: ...


class SimFaults(Protocol):
    """Fault hooks of the simulated robot (``sim.embedded.SimFaults`` or the direct feed)."""

    def drop_laser(self) -> None: ...

    def restore_laser(self) -> None: ...

    def drop_compass(self) -> None: ...

    def restore_compass(self) -> None: ...

    def stall_plc(self) -> None: ...

    def resume_plc(self) -> None: ...


class SimulatedRobot(SimFaults, Protocol):
    """The simulated robot as tests and the console's fault tools see it (``runtime.sim``;
    built by ``server.devices.wiring``). The runtime itself never uses it."""

    @property
    def simulation(self) -> Simulation: ...

    @property
    def plc_emulator(self) -> PlcEmulator | None: ...

    @property
    def track_history(self) -> deque[tuple[int, float, float]]: ...

    def true_pose(self) -> Pose2D: ...

    def plc_commands(self) -> PlcCommands: ...
