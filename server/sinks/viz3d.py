"""The 3D view: a viser output adapter fed from the runtime.

viser runs its own websocket/HTTP server on a background thread with its own event loop.
We bind it to a random port on 127.0.0.1 only: it has no auth, no Origin check, and any
client can ask it to open a public share tunnel. A gate (:mod:`server.sinks.viser_gate`)
refuses any request whose Host is not ``127.0.0.1:<port>`` or that lacks this start's
secret, so browsers reach it exclusively through the authenticated ``/viser/`` proxy in
:mod:`server.sinks.viser_proxy`, which sends the secret and drops share-tunnel requests.

The scene:

* ``/map``: the occupancy grid as a textured plane, upsampled nearest-neighbour (viser's
  image texture has no filter option, so a 1-texel-per-cell image would be drawn blurred);
  pushed at most every ``map_period_s``.
* ``/robot``: the robot frame (T_world_robot), and ``/robot/scan`` the latest scan as a point
  cloud *child* of it, so the points keep small robot-frame coordinates (viser sends float16
  points by default; world coordinates tens of metres out would be quantised to centimetres).
* ``/trail``: the path driven, as line segments.

Updates are latest-value-wins: the runtime calls ``update_*`` from its event loop (cheap:
it only stores the value), and a worker thread encodes and pushes at a fixed rate, so PNG
encoding never blocks the mapper.
"""

from __future__ import annotations

import contextlib
import math
import threading
from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt

from mapping.types import Pose2D
from server.maps.frame import MapFrame
from server.maps.palette import ROBOT_RGB, SCAN_RGB, TRAIL_RGB, cell_rgb
from server.sinks.viser_gate import gated_viser

_MAX_TEXTURE_PX = 2048


def occupancy_to_texture(
    occupancy: npt.NDArray[np.int8],
    max_px: int = _MAX_TEXTURE_PX,
    edited: npt.NDArray[np.bool_] | None = None,
) -> npt.NDArray[np.uint8]:
    """Turn an occupancy grid (row 0 = lowest y) into an RGB texture (row 0 = highest y) in
    the 2D map's colours (``server.maps.palette``), hand-edited cells tinted when ``edited``
    is given, upsampled by the largest whole factor that keeps both sides within ``max_px``."""
    occ = np.asarray(occupancy)
    rgb = cell_rgb(occ, edited)
    height, width = int(occ.shape[0]), int(occ.shape[1])
    factor = max(1, min(8, max_px // max(1, width), max_px // max(1, height)))
    if factor > 1:
        rgb = np.repeat(np.repeat(rgb, factor, axis=0), factor, axis=1)
    return np.ascontiguousarray(rgb)


def yaw_to_wxyz(theta_rad: float) -> tuple[float, float, float, float]:
    """Quaternion (w, x, y, z) of a rotation by ``theta_rad`` about +z."""
    return (math.cos(theta_rad / 2.0), 0.0, 0.0, math.sin(theta_rad / 2.0))


class Viz3D:
    """Owns a loopback-only viser server and keeps its scene in step with the runtime.

    Call order: ``start()`` once (from the lifespan), then ``update_*`` any time from any
    thread, then ``stop()``. ``port`` is valid after ``start()``.
    """

    def __init__(
        self,
        *,
        port: int = 0,
        map_period_s: float = 1.0,
        pose_period_s: float = 0.1,
        trail_max_points: int = 5000,
        server_factory: Callable[..., Any] | None = None,
    ) -> None:
        self._port_request = port
        self._map_period_s = map_period_s
        self._pose_period_s = pose_period_s
        self._trail_max = trail_max_points
        self._factory = server_factory
        self._server: Any = None
        self._lock = threading.Lock()
        self._wake = threading.Condition(self._lock)
        self._pending_map: MapFrame | None = None
        self._last_map: MapFrame | None = None
        self._mark_edits = True
        self._force_map = False
        self._pending_pose: Pose2D | None = None
        self._pending_scan: npt.NDArray[np.float32] | None = None
        self._trail: list[tuple[float, float]] = []
        self._stopping = False
        self._thread: threading.Thread | None = None
        self._handles: dict[str, Any] = {}
        #: The per-start secret the proxy sends (``viser_gate.SECRET_HEADER``); set by ``start``.
        self.secret: str | None = None
        self.maps_pushed = 0
        self.poses_pushed = 0

    @property
    def port(self) -> int:
        """The loopback port viser listens on."""
        if self._server is None:
            raise RuntimeError("Viz3D.start() has not been called")
        return int(self._server.get_port())

    def start(self) -> None:
        """Start viser on 127.0.0.1 and the push thread."""
        if self._factory is None:
            import viser

            self._factory = viser.ViserServer
        # A random loopback port (port 0), behind the Host + secret gate (server.sinks.viser_gate).
        self._server, self.secret = gated_viser(
            self._factory, host="127.0.0.1", port=self._port_request, verbose=False
        )
        server = self._server
        with contextlib.suppress(AttributeError, TypeError):  # older viser without the flag
            server.gui.configure_theme(show_share_button=False)
        scene = server.scene
        scene.set_up_direction("+z")
        self._handles["robot"] = scene.add_frame("/robot", axes_length=0.4, axes_radius=0.02)
        scene.add_box("/robot/body", color=ROBOT_RGB, dimensions=(1.0, 0.5, 0.4), position=(0.0, 0.0, 0.2))
        self._thread = threading.Thread(target=self._run, name="viz3d", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop the push thread and the viser server."""
        with self._wake:
            self._stopping = True
            self._wake.notify_all()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        if self._server is not None:
            self._server.stop()
            self._server = None

    # Called from the runtime: store only, never block.
    def update_map(self, frame: MapFrame) -> None:
        """Offer a new map snapshot (the latest one wins)."""
        with self._wake:
            self._pending_map = frame
            self._wake.notify()

    @property
    def last_frame(self) -> MapFrame | None:
        """The map snapshot pushed last (None before the first)."""
        return self._last_map

    @property
    def mark_edits(self) -> bool:
        """Whether hand-edited (revision) cells are tinted (``server.maps.palette``)."""
        return self._mark_edits

    def set_mark_edits(self, on: bool) -> None:
        """Tint hand-edited cells or not; the last map is pushed again at once. The 3D view
        is one scene for every viewer, so this is one switch for all of them."""
        with self._wake:
            self._mark_edits = bool(on)
            if self._pending_map is None:
                self._pending_map = self._last_map
            self._force_map = True
            self._wake.notify()

    def update_pose(self, pose: Pose2D) -> None:
        """Offer the robot pose T_world_robot (latest wins; every pose extends the trail)."""
        with self._wake:
            self._pending_pose = pose
            if not self._trail or math.dist(self._trail[-1], (pose.x_m, pose.y_m)) > 0.05:
                self._trail.append((pose.x_m, pose.y_m))
                del self._trail[: -self._trail_max]
            self._wake.notify()

    def update_scan(self, points_robot_xy: npt.NDArray[np.float32]) -> None:
        """Offer the latest scan as (N, 2) points in the robot frame, metres."""
        with self._wake:
            self._pending_scan = np.asarray(points_robot_xy, dtype=np.float32)
            self._wake.notify()

    # Worker thread.
    def _run(self) -> None:
        import time

        last_map = -math.inf
        while True:
            with self._wake:
                self._wake.wait(timeout=self._pose_period_s)
                if self._stopping:
                    return
                now = time.monotonic()
                frame = None
                due = now - last_map >= self._map_period_s or self._force_map
                if self._pending_map is not None and due:
                    frame, self._pending_map = self._pending_map, None
                    self._last_map, self._force_map = frame, False
                    last_map = now
                mark = self._mark_edits
                pose, self._pending_pose = self._pending_pose, None
                scan, self._pending_scan = self._pending_scan, None
                trail = list(self._trail) if pose is not None else None
            try:
                self._push(frame, pose, scan, trail, mark)
            except Exception:  # viser shutting down underneath us; the next push retries
                if self._stopping:
                    return

    def _push(
        self,
        frame: MapFrame | None,
        pose: Pose2D | None,
        scan: npt.NDArray[np.float32] | None,
        trail: list[tuple[float, float]] | None,
        mark_edits: bool = True,
    ) -> None:
        server = self._server
        if server is None:
            return
        with server.atomic():
            if frame is not None:
                self._push_map(frame, mark_edits)
            if pose is not None:
                robot = self._handles["robot"]
                robot.position = (pose.x_m, pose.y_m, 0.0)
                robot.wxyz = yaw_to_wxyz(pose.theta_rad)
                self.poses_pushed += 1
            if scan is not None and len(scan):
                pts = np.zeros((len(scan), 3), dtype=np.float32)
                pts[:, :2] = scan[:, :2]
                pts[:, 2] = 0.25
                if "scan" in self._handles:
                    self._handles["scan"].points = pts
                else:
                    self._handles["scan"] = server.scene.add_point_cloud(
                        "/robot/scan", pts, colors=SCAN_RGB, point_size=0.04
                    )
            if trail is not None and len(trail) >= 2:
                xy = np.asarray(trail, dtype=np.float32)
                segs = np.zeros((len(xy) - 1, 2, 3), dtype=np.float32)
                segs[:, 0, :2] = xy[:-1]
                segs[:, 1, :2] = xy[1:]
                segs[:, :, 2] = 0.02
                self._handles["trail"] = server.scene.add_line_segments(
                    "/trail", segs, colors=TRAIL_RGB, thickness=0.03
                )
        server.flush()

    def _push_map(self, frame: MapFrame, mark_edits: bool) -> None:
        edited = frame.edited if mark_edits else None
        if edited is not None and edited.shape != frame.occupancy.shape:
            edited = None  # read across a grid growth: the next frame marks them again
        texture = occupancy_to_texture(frame.occupancy, edited=edited)
        height, width = frame.occupancy.shape
        w_m, h_m = width * frame.resolution_m, height * frame.resolution_m
        centre = (frame.origin_x_m + w_m / 2.0, frame.origin_y_m + h_m / 2.0, 0.0)
        self._handles["map"] = self._server.scene.add_image(
            "/map",
            texture,
            render_width=w_m,
            render_height=h_m,
            format="png",
            cast_shadow=False,
            receive_shadow=False,
            position=centre,
        )
        self.maps_pushed += 1
