"""Optional live Foxglove websocket server (foxglove-sdk) publishing scan, pose and grid.

The Foxglove app connects to ``ws://HOST:PORT`` (subprotocol ``foxglove.sdk.v1``) and
sees the topics ``/laser/scan`` (``foxglove.LaserScan``), ``/pose`` (``PoseInFrame``),
``/tf`` (``FrameTransform``: map -> base_link -> laser) and ``/map`` (``Grid``). It binds to
loopback by default: there is no authentication on this port, so reach it from another
machine through an SSH tunnel rather than binding it wider.

The bridge owns its own SDK ``Context``, so it never mixes with a recording's channels, and
the SDK runs the server on its own threads; ``publish_*`` calls are cheap and thread-safe.
"""

from __future__ import annotations

import threading
from typing import Any

from mapping.types import Pose2D
from server.sinks import foxglove_msgs as fm
from server.sinks.foxglove_msgs import GridLike, ScanLike

DEFAULT_PORT = 8765


class FoxgloveBridge:
    """``start()``, then ``publish_*`` as data arrives, then ``stop()``.

    Args:
        host: bind address (default loopback).
        port: TCP port; 0 picks a free one (see :attr:`port` after ``start``).
        grid_period_s: the minimum time between two ``/map`` messages (grids are large).
        laser_mount: T_base_link_laser for the ``/tf`` tree.
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = DEFAULT_PORT,
        *,
        grid_period_s: float = 1.0,
        laser_mount: Pose2D | None = None,
    ) -> None:
        self.host = host
        self._requested_port = port
        self._grid_period_ns = round(grid_period_s * 1e9)
        self._laser_mount = laser_mount if laser_mount is not None else Pose2D(0.3, 0.0, 0.0)
        self._lock = threading.Lock()
        self._server: Any = None
        self._channels: dict[str, Any] = {}
        self._last_grid_ns: int | None = None

    @property
    def running(self) -> bool:
        return self._server is not None

    @property
    def port(self) -> int:
        """The bound port (the requested one until started)."""
        return int(self._server.port) if self._server is not None else self._requested_port

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def start(self) -> None:
        """Bind and start serving (idempotent).

        Raises:
            OSError: the port cannot be bound.
        """
        import foxglove
        from foxglove.channels import FrameTransformChannel, GridChannel, LaserScanChannel, PoseInFrameChannel

        with self._lock:
            if self._server is not None:
                return
            ctx = foxglove.Context()
            channels = {
                "/laser/scan": LaserScanChannel("/laser/scan", context=ctx),
                "/pose": PoseInFrameChannel("/pose", context=ctx),
                "/tf": FrameTransformChannel("/tf", context=ctx),
                "/map": GridChannel("/map", context=ctx),
            }
            try:
                server = foxglove.start_server(
                    name="amr-console", host=self.host, port=self._requested_port, context=ctx
                )
            except Exception as exc:  # the SDK reports bind failures as its own error type
                raise OSError(
                    f"cannot start the Foxglove bridge on {self.host}:{self._requested_port}: {exc}"
                ) from exc
            self._context, self._channels, self._server = ctx, channels, server

    def stop(self) -> None:
        """Stop serving (idempotent)."""
        with self._lock:
            server, self._server = self._server, None
            self._channels = {}
        if server is not None:
            server.stop()

    def _log(self, topic: str, msg: Any, log_time_ns: int) -> None:
        with self._lock:
            channel = self._channels.get(topic)
            if channel is not None:
                channel.log(msg, log_time=log_time_ns)

    def publish_scan(self, scan: ScanLike) -> None:
        if self.running:
            self._log("/laser/scan", fm.laser_scan(scan), int(scan.host_stamp_ns))

    def publish_pose(self, stamp_ns: int, pose: Pose2D) -> None:
        if not self.running:
            return
        self._log("/pose", fm.pose_in_frame(stamp_ns, pose), stamp_ns)
        self._log("/tf", fm.frame_transform(stamp_ns, "map", "base_link", pose), stamp_ns)
        self._log("/tf", fm.frame_transform(stamp_ns, "base_link", "laser", self._laser_mount), stamp_ns)

    def publish_grid(self, stamp_ns: int, grid: GridLike, *, force: bool = False) -> bool:
        """Publish the grid unless the last one is under ``grid_period_s`` old (or ``force``)."""
        if not self.running:
            return False
        with self._lock:
            last = self._last_grid_ns
            if not force and last is not None and stamp_ns - last < self._grid_period_ns:
                return False
            self._last_grid_ns = stamp_ns
        self._log("/map", fm.grid(stamp_ns, grid), stamp_ns)
        return True
