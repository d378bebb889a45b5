"""Recording a run to MCAP with Foxglove schemas (the Foxglove app opens the file).

Topics (``RAW_TOPICS`` are what ``amr-console replay RUN.mcap`` rebuilds the map from;
``mapping.logs.mcap_log`` reads them back):

| topic | encoding / schema | contents |
| --- | --- | --- |
| ``/laser/raw`` | JSON, ``amr.LaserRaw`` | URG reply: mm (codes < 20 kept), steps, cluster, device ms |
| ``/encoders`` | JSON, ``amr.Encoders`` | cumulative left/right counts as the PLC reports them |
| ``/compass`` | JSON, ``amr.Compass`` | yaw/pitch/roll in radians (REP-103, yaw CCW) |
| ``/plc/telemetry`` | JSON, ``amr.PlcTelemetry`` | every telemetry field the PLC driver reports |
| ``/operator/commands`` | JSON, ``amr.OperatorCommand`` | each operator command, with its type name |
| ``/laser/scan`` | Foxglove ``LaserScan`` | the scan in metres, frame ``laser`` (for viewing) |
| ``/pose`` | Foxglove ``PoseInFrame`` | estimated T_map_base_link |
| ``/tf`` | Foxglove ``FrameTransform`` | map -> base_link (so the 3D panel places the scan) |
| ``/map`` | Foxglove ``Grid`` | int8 grid (-1 unknown, 0..100), ``grid_period_s`` apart |
| ``/camera/image`` | Foxglove ``CompressedImage`` | the selected camera as JPEG, frame ``camera<n>`` |

Every JSON message carries ``stamp_ns`` (the sample's own time, integer ns). The MCAP log
time of each message is the recorder's clock at the call, made strictly increasing, so
reading the file in log-time order reproduces the order in which the live mapper was fed.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import threading
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from mapping.logs.mcap_log import RAW_TOPICS, TOPIC_COMPASS, TOPIC_ENCODERS, TOPIC_LASER_RAW
from mapping.types import Pose2D
from server.errors import RecorderError
from server.sinks import foxglove_msgs as fm
from server.sinks.foxglove_msgs import GridLike, ScanLike

__all__ = ["RAW_TOPICS", "Recorder", "RecorderError"]

TOPIC_TELEMETRY = "/plc/telemetry"
TOPIC_COMMANDS = "/operator/commands"
TOPIC_SCAN = "/laser/scan"
TOPIC_POSE = "/pose"
TOPIC_TF = "/tf"
TOPIC_MAP = "/map"
TOPIC_CAMERA = "/camera/image"
#: Written into the MCAP metadata record ``amr-console`` so readers can tell our files apart.
FORMAT_VERSION = "1"


def _object_schema(title: str, properties: dict[str, Any]) -> dict[str, Any]:
    return {
        "title": title,
        "type": "object",
        "properties": {"stamp_ns": {"type": "integer"}, **properties},
        "required": ["stamp_ns", *properties],
    }


_INT = {"type": "integer"}
_NUM = {"type": "number"}
SCHEMAS: dict[str, dict[str, Any]] = {
    TOPIC_LASER_RAW: _object_schema(
        "amr.LaserRaw",
        {
            "device_stamp_ms": _INT,
            "first_step": _INT,
            "last_step": _INT,
            "cluster": _INT,
            "ranges_mm": {"type": "array", "items": _INT},
        },
    ),
    TOPIC_ENCODERS: _object_schema("amr.Encoders", {"left_count": _INT, "right_count": _INT}),
    TOPIC_COMPASS: _object_schema("amr.Compass", {"yaw_rad": _NUM, "pitch_rad": _NUM, "roll_rad": _NUM}),
    TOPIC_TELEMETRY: {"title": "amr.PlcTelemetry", "type": "object", "properties": {"stamp_ns": _INT}},
    TOPIC_COMMANDS: {
        "title": "amr.OperatorCommand",
        "type": "object",
        "properties": {"stamp_ns": _INT, "type": {"type": "string"}},
        "required": ["stamp_ns", "type"],
    },
}


def _jsonable(value: Any) -> Any:
    """Plain JSON values from dataclasses, enums, tuples and numpy scalars/arrays."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, enum.Enum):
        return _jsonable(value.value)
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


class Recorder:
    """Writes one MCAP file. ``start()``, then any ``record_*`` calls, then ``stop()``.

    ``record_*`` calls before ``start()`` or after ``stop()`` are ignored (so callers can
    forward every sample unconditionally). Calls are thread-safe.

    Args:
        path: the MCAP file to create; it must not exist unless ``allow_overwrite``.
        clock: ns clock for the MCAP log times (default ``time.time_ns``).
        grid_period_s: the minimum time between two ``/map`` messages.
        laser_mount: T_base_link_laser, published as a static transform for viewing.
        metadata: extra strings for the file's ``amr-console`` metadata record (e.g. the
            robot configuration as JSON, so a replay can use the same one); read back
            with ``mapping.logs.mcap_log.read_metadata``.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        clock: Callable[[], int] = time.time_ns,
        grid_period_s: float = 1.0,
        allow_overwrite: bool = False,
        laser_mount: Pose2D | None = None,
        metadata: Mapping[str, str] | None = None,
    ) -> None:
        self.path = Path(path)
        self._metadata = {str(k): str(v) for k, v in (metadata or {}).items()}
        self._clock = clock
        self._grid_period_ns = round(grid_period_s * 1e9)
        self._allow_overwrite = allow_overwrite
        self._laser_mount = laser_mount if laser_mount is not None else Pose2D(0.3, 0.0, 0.0)
        self._lock = threading.Lock()
        self._writer: Any = None
        self._channels: dict[str, Any] = {}
        self._last_log_ns = -1
        self._last_grid_ns: int | None = None
        self.messages = 0

    @property
    def active(self) -> bool:
        return self._writer is not None

    def start(self) -> None:
        """Create the file and its channels.

        Raises:
            RecorderError: the file exists (and overwriting is off) or cannot be created.
        """
        import foxglove
        from foxglove.channels import (
            CompressedImageChannel,
            FrameTransformChannel,
            GridChannel,
            LaserScanChannel,
            PoseInFrameChannel,
        )

        with self._lock:
            if self._writer is not None:
                return
            if self.path.exists() and not self._allow_overwrite:
                raise RecorderError(f"{self.path}: already exists; choose another recording name")
            if not self.path.parent.is_dir():
                raise RecorderError(f"{self.path.parent}: no such folder for the recording")
            ctx = foxglove.Context()
            try:
                writer = foxglove.open_mcap(self.path, allow_overwrite=self._allow_overwrite, context=ctx)
            except Exception as exc:  # the SDK raises its own error types for I/O failures
                raise RecorderError(f"{self.path}: cannot create the recording: {exc}") from exc
            channels: dict[str, Any] = {
                topic: foxglove.Channel(topic, schema=schema, context=ctx)
                for topic, schema in SCHEMAS.items()
            }
            channels[TOPIC_SCAN] = LaserScanChannel(TOPIC_SCAN, context=ctx)
            channels[TOPIC_POSE] = PoseInFrameChannel(TOPIC_POSE, context=ctx)
            channels[TOPIC_TF] = FrameTransformChannel(TOPIC_TF, context=ctx)
            channels[TOPIC_MAP] = GridChannel(TOPIC_MAP, context=ctx)
            channels[TOPIC_CAMERA] = CompressedImageChannel(TOPIC_CAMERA, context=ctx)
            writer.write_metadata("amr-console", {**self._metadata, "format_version": FORMAT_VERSION})
            self._context = ctx
            self._channels = channels
            self._writer = writer
            self._last_grid_ns = None

    def stop(self) -> None:
        """Finish and close the file (idempotent)."""
        with self._lock:
            writer, self._writer = self._writer, None
            self._channels = {}
        if writer is not None:
            writer.close()

    def __enter__(self) -> Recorder:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _log_time(self) -> int:
        t = max(self._clock(), self._last_log_ns + 1)
        self._last_log_ns = t
        return t

    def _log(self, topic: str, msg: Any) -> None:
        """Log under the lock; caller holds it and has checked ``active``."""
        self._channels[topic].log(msg, log_time=self._log_time())
        self.messages += 1

    def record_scan(self, scan: ScanLike) -> None:
        """A raw laser reply (``/laser/raw``) and its metric view (``/laser/scan``)."""
        ranges = np.asarray(scan.ranges_mm, dtype=np.uint32)
        raw = {
            "stamp_ns": int(scan.host_stamp_ns),
            "device_stamp_ms": int(scan.device_stamp_ms),
            "first_step": int(scan.first_step),
            "last_step": int(scan.last_step),
            "cluster": int(scan.cluster),
            "ranges_mm": ranges.tolist(),
        }
        view = fm.laser_scan(scan)
        with self._lock:
            if self._writer is None:
                return
            self._log(TOPIC_LASER_RAW, raw)
            self._log(TOPIC_SCAN, view)

    def record_image(self, stamp_ns: int, jpeg: bytes, camera: int) -> None:
        """One camera frame (``/camera/image``, JPEG), in frame ``camera<n>``."""
        from foxglove.messages import CompressedImage

        msg = CompressedImage(
            timestamp=fm.timestamp(stamp_ns), frame_id=f"camera{camera}", data=jpeg, format="jpeg"
        )
        with self._lock:
            if self._writer is None:
                return
            self._log(TOPIC_CAMERA, msg)

    def record_encoders(self, stamp_ns: int, left_count: int, right_count: int) -> None:
        self._record_json(
            TOPIC_ENCODERS,
            {"stamp_ns": int(stamp_ns), "left_count": int(left_count), "right_count": int(right_count)},
        )

    def record_compass(self, stamp_ns: int, yaw_rad: float, pitch_rad: float, roll_rad: float) -> None:
        self._record_json(
            TOPIC_COMPASS,
            {"stamp_ns": int(stamp_ns), "yaw_rad": yaw_rad, "pitch_rad": pitch_rad, "roll_rad": roll_rad},
        )

    def record_telemetry(self, stamp_ns: int, telemetry: object) -> None:
        """PLC telemetry: a dataclass (``PlcTelemetry``) or mapping, stored field by field."""
        body = _jsonable(telemetry)
        if not isinstance(body, dict):
            body = {"value": body}
        self._record_json(TOPIC_TELEMETRY, {**body, "stamp_ns": int(stamp_ns)})

    def record_command(self, stamp_ns: int, command: object) -> None:
        """An operator command (a wire-message dataclass); ``type`` is its class name."""
        body = _jsonable(command)
        if not isinstance(body, dict):
            body = {"value": body}
        name = body.get("type") if isinstance(body.get("type"), str) else type(command).__name__
        self._record_json(TOPIC_COMMANDS, {**body, "type": name, "stamp_ns": int(stamp_ns)})

    def record_pose(self, stamp_ns: int, pose: Pose2D) -> None:
        """The estimated T_map_base_link (``/pose``, and ``/tf`` with the laser mount)."""
        msgs = (
            fm.pose_in_frame(stamp_ns, pose),
            fm.frame_transform(stamp_ns, "map", "base_link", pose),
            fm.frame_transform(stamp_ns, "base_link", "laser", self._laser_mount),
        )
        with self._lock:
            if self._writer is None:
                return
            self._log(TOPIC_POSE, msgs[0])
            self._log(TOPIC_TF, msgs[1])
            self._log(TOPIC_TF, msgs[2])

    def record_grid(self, stamp_ns: int, grid: GridLike, *, force: bool = False) -> bool:
        """The occupancy grid as a Foxglove ``Grid`` (int8 cells, row 0 = lowest y).

        Skipped (returns False) when the last one is less than ``grid_period_s`` old,
        unless ``force``.
        """
        with self._lock:
            if self._writer is None:
                return False
            last = self._last_grid_ns
            if not force and last is not None and stamp_ns - last < self._grid_period_ns:
                return False
            self._last_grid_ns = int(stamp_ns)
        msg = fm.grid(stamp_ns, grid)
        with self._lock:
            if self._writer is None:
                return False
            self._log(TOPIC_MAP, msg)
        return True

    def _record_json(self, topic: str, body: dict[str, Any]) -> None:
        with self._lock:
            if self._writer is None:
                return
            self._log(topic, body)
