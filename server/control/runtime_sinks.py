"""The runtime's outputs besides the websockets: the MCAP recording (start, stop, the
published ``RecordingState``), the 3D view's feed and the corrected map after a
re-composition. A mixin of :class:`~server.control.runtime.RobotRuntime`, which provides the
attributes declared here.

The recorder itself (``server.sinks.recorder``) is handed in by the app as
``recorder_factory``, so ``server.control`` imports nothing from ``server.sinks``.
"""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import numpy.typing as npt

from mapping.config import robot_config_to_dict
from mapping.mapper import Mapper
from mapping.types import Pose2D
from server.control.ports import FoxgloveSink, RecorderFactory, RecorderSink, View3D
from server.errors import ServerError
from server.maps.frame import MapFrame
from server.stream import protocol as p
from server.stream.hub import Hub


class RuntimeSinks:
    """Recording control, the 3D view feed and the re-composed map's fan-out."""

    mapper: Mapper
    hub: Hub
    recording: p.RecordingState
    recorder: RecorderSink | None
    recorder_factory: RecorderFactory | None
    recordings_dir: Path | None
    viz: View3D | None
    foxglove: FoxgloveSink | None
    _clock: Callable[[], int]
    _pose_stamp_ns: int
    _viz_map_ns: int
    _viz_job: asyncio.Future[None] | None

    def set_recording(self, state: p.RecordingState) -> None:
        self.recording = state
        self.hub.publish("RecordingState", p.encode_json(state))

    def recording_action(self, action: str) -> str | None:
        """Start or stop the MCAP recording; returns a refusal reason or None."""
        if action == "stop":
            if self.recorder is None:
                return "not recording"
            rec, self.recorder = self.recorder, None
            rec.stop()
            self.set_recording(p.RecordingState(False, str(rec.path)))
            return None
        if self.recorder is not None:
            return f"already recording to {self.recorder.path}"
        if self.recordings_dir is None:
            return "recording is not configured"
        name = time.strftime("run-%Y%m%d-%H%M%S.mcap", time.gmtime())
        return self.start_recording(self.recordings_dir / name)

    def start_recording(self, path: Path) -> str | None:
        """Record to ``path`` with ``recorder_factory`` (the app wires ``server.sinks.recorder``);
        returns a refusal reason or None."""
        if self.recorder_factory is None:
            return "recording is not configured"
        mount = self.mapper.config.laser_mount
        # The robot configuration goes into the file, so replay rebuilds the map from it alone.
        recorded = {"robot_config": json.dumps(robot_config_to_dict(self.mapper.config))}
        try:
            rec = self.recorder_factory(
                path, laser_mount=Pose2D(mount.x_m, mount.y_m, mount.yaw_rad), metadata=recorded
            )
            path.parent.mkdir(parents=True, exist_ok=True)
            rec.start()
        except (ServerError, OSError) as exc:  # RecorderError is a ServerError
            return str(exc)
        self.recorder = rec
        self.set_recording(p.RecordingState(True, str(path)))
        return None

    def _map_recomposed(self, tiles: set[tuple[int, int]]) -> None:
        """A re-composition was swapped in: stream its tiles, and give the recording and the
        Foxglove bridge the corrected map now rather than at their next period."""
        self.hub.map_changed(tiles)
        stamp = self._pose_stamp_ns or self._clock()
        if self.recorder is not None:
            self.recorder.record_grid(stamp, self.mapper.grid, force=True)
        if self.foxglove is not None:
            self.foxglove.publish_grid(stamp, self.mapper.grid, force=True)

    def _feed_viz(self, viz: View3D, pose: Pose2D, robot_pts: npt.NDArray[np.float64]) -> None:
        viz.update_pose(pose)
        viz.update_scan(np.asarray(robot_pts, dtype=np.float32))
        now = self._clock()
        # A whole-map copy at most once a second, one at a time, on a worker thread (an
        # 2048 x 2048 map takes tens of ms to composite: never on the loop).
        if now - self._viz_map_ns >= 1_000_000_000 and (self._viz_job is None or self._viz_job.done()):
            self._viz_map_ns = now
            self._viz_job = asyncio.ensure_future(asyncio.to_thread(self._viz_map_frame, viz))

    def _viz_map_frame(self, viz: View3D) -> None:
        """On a worker thread: the composited map for the 3D view. The grid may change while
        it is read (as for the snapshots, ``MapStream.prepare_snapshot``); a frame whose
        geometry changed meanwhile is dropped, the next one comes a second later."""
        g = self.mapper.grid
        geometry = (g.origin_x_m, g.origin_y_m, g.resolution_m, g.width, g.height)
        occ = self.hub.stream.occupancy(wait=True)
        if occ.shape != (geometry[4], geometry[3]) or self.mapper.grid is not g:
            return
        edited = self.hub.stream.edited(wait=True)
        viz.update_map(MapFrame(occ, geometry[0], geometry[1], geometry[2], edited))
