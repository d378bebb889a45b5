"""Local control for a tracked robot: pure pursuit with a scan-based footprint check.

``PathTracker`` turns a planned path and the current pose into a ``(linear_mps,
angular_radps)`` request, the same pair the operator's joystick sends, so the runtime hands
it to the safety supervisor exactly like teleop (lease, e-stop, clamp, ramp, IR and tip
guards still apply). It never talks to the PLC.

Tracks (``mapping.kinematics``): a skid-steered body turns on the spot, so the tracker
rotates in place when the path turns sharply, and at the goal to the requested heading.
Each track's ground speed is ``v -+ omega B / 2`` and must stay within ``max_track_mps``
(both are scaled down together, keeping the curvature). Slip makes the tracks cover less
ground than they turn: ``compensate_slip`` gives the request that yields the wanted body
motion under the calibrated slip rates. Speed and acceleration limits apply on top.

Collision check: before answering, the tracker rolls the candidate command forward for
``horizon_s`` (at least until it could stop, and at least ``min_free_m`` of travel) and
tests the footprint rectangle plus ``margin_m`` against the latest scan points at every
step; it then tries half speed, a turn on the spot toward the path (either way round for
the final turn), a slow reverse when something is already inside the margin, and finally
stops and reports ``blocked``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from mapping.kinematics import KinematicsConfig
from mapping.types import Pose2D, wrap_angle

PointArray = npt.NDArray[np.float64]
Status = Literal["idle", "tracking", "rotating", "arrived", "blocked"]


@dataclass(frozen=True, slots=True)
class ControllerConfig:
    """Limits and gains of the path tracker (SI units)."""

    max_linear_mps: float = 0.4
    max_angular_radps: float = 0.8
    max_linear_accel_mps2: float = 0.5
    max_angular_accel_radps2: float = 1.5
    max_track_mps: float = 0.5
    lookahead_m: float = 0.6
    #: Turn on the spot while the lookahead point is more than this off the heading.
    rotate_above_rad: float = math.radians(40.0)
    heading_gain: float = 1.8
    goal_tolerance_m: float = 0.08
    heading_tolerance_rad: float = math.radians(4.0)
    slow_radius_m: float = 0.8
    min_linear_mps: float = 0.06
    length_m: float = 1.0
    width_m: float = 0.5
    margin_m: float = 0.04
    horizon_s: float = 1.0
    horizon_step_s: float = 0.1
    #: Free distance a translating candidate needs ahead of the footprint (plus margin).
    min_free_m: float = 0.15
    #: Speed of the last-resort reverse when nothing else is collision-free, and how far it
    #: backs off once started (so the body gets room to turn rather than dithering).
    backoff_mps: float = 0.08
    backoff_m: float = 0.15
    #: The laser's field of view round the heading: the map's obstacle cells are checked
    #: only outside it, less ``map_overlap_rad`` (where the scan cannot see).
    laser_fov_rad: float = math.radians(240.0)
    map_overlap_rad: float = math.radians(20.0)

    def __post_init__(self) -> None:
        for key in (
            "max_linear_mps",
            "max_angular_radps",
            "max_linear_accel_mps2",
            "max_angular_accel_radps2",
            "max_track_mps",
            "lookahead_m",
            "goal_tolerance_m",
            "heading_tolerance_rad",
            "length_m",
            "width_m",
            "horizon_s",
            "horizon_step_s",
        ):
            value = getattr(self, key)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{key}: must be a positive number, got {value}")


@dataclass(frozen=True, slots=True)
class ControlOutput:
    """One control step: the velocity request, what the tracker is doing and, when it is
    blocked, why."""

    linear_mps: float
    angular_radps: float
    status: Status
    reason: str | None = None
    distance_to_goal_m: float = math.nan


def compensate_slip(linear_mps: float, angular_radps: float, kin: KinematicsConfig) -> tuple[float, float]:
    """The (v, omega) request whose theoretical track speeds give the body motion (v, omega)
    under the slip rates of ``kin`` (the inverse of ``mapping.kinematics.body_velocity``,
    expressed back through the same tread)."""
    b = kin.effective_tread_m
    left = (linear_mps - 0.5 * angular_radps * b) / (1.0 - kin.slip_left)
    right = (linear_mps + 0.5 * angular_radps * b) / (1.0 - kin.slip_right)
    return 0.5 * (left + right), (right - left) / b


def footprint_hits(
    points_robot: PointArray, x_m: float, y_m: float, theta_rad: float, half_l: float, half_w: float
) -> bool:
    """True if any point (robot frame of the *current* pose) lies inside the rectangle of a
    body at (x, y, theta) in that same frame."""
    if points_robot.size == 0:
        return False
    c, s = math.cos(theta_rad), math.sin(theta_rad)
    dx = points_robot[:, 0] - x_m
    dy = points_robot[:, 1] - y_m
    lx = c * dx + s * dy
    ly = -s * dx + c * dy
    return bool(np.any((np.abs(lx) <= half_l) & (np.abs(ly) <= half_w)))


def _approach(value: float, target: float, step: float) -> float:
    return min(target, value + step) if target > value else max(target, value - step)


class PathTracker:
    """Pure pursuit along a path, ending in a turn to the goal heading.

    ``set_path`` installs a path (keeps the current speed, so a replan is seamless);
    ``step`` answers one control period. Stateful but clock-free: ``dt_s`` is given.
    """

    def __init__(
        self, config: ControllerConfig | None = None, kinematics: KinematicsConfig | None = None
    ) -> None:
        self.config = config if config is not None else ControllerConfig()
        self.kinematics = kinematics
        self._path: PointArray = np.zeros((0, 2))
        self._cum: PointArray = np.zeros(0)
        self._goal_heading: float | None = None
        self._index = 0
        self._final_turn = False
        self._turn_dir = 0.0  # in the final turn: the direction committed to (0 = none)
        self._backing_m = 0.0  # a last-resort back-off still to drive
        self._v = 0.0
        self._w = 0.0

    @property
    def progress_index(self) -> int:
        """Index of the path point the robot has reached (monotonic along one path)."""
        return self._index

    @property
    def path(self) -> PointArray:
        return self._path

    def set_path(self, path_xy: npt.ArrayLike, goal_heading_rad: float | None) -> None:
        p = np.asarray(path_xy, dtype=np.float64).reshape(-1, 2)
        if len(p) == 0:
            raise ValueError("a path needs at least one point")
        self._path = p
        seg = np.hypot(*np.diff(p, axis=0).T) if len(p) > 1 else np.zeros(0)
        self._cum = np.concatenate(([0.0], np.cumsum(seg)))
        self._goal_heading = goal_heading_rad
        self._index = 0
        self._final_turn = False
        self._turn_dir = 0.0

    def clear(self) -> None:
        self._path = np.zeros((0, 2))
        self._cum = np.zeros(0)
        self._v = self._w = 0.0
        self._backing_m = 0.0

    def remaining_m(self, pose: Pose2D) -> float:
        if len(self._path) == 0:
            return 0.0
        i = self._index
        d = math.hypot(self._path[i, 0] - pose.x_m, self._path[i, 1] - pose.y_m)
        return d + float(self._cum[-1] - self._cum[i])

    # --- one control period -------------------------------------------------------------

    def step(
        self,
        pose: Pose2D,
        scan_world: npt.ArrayLike | None,
        dt_s: float,
        map_world: npt.ArrayLike | None = None,
    ) -> ControlOutput:
        """The request for this period; ``scan_world`` are the latest scan hits [n, 2] in the
        same frame as the pose and the path (None: no collision check); ``map_world`` the
        map's obstacle cells round the robot (``mapping.planning.local_obstacles``), checked
        against the bare rectangle: they cover what the laser cannot see (behind the body
        when it turns on the spot), and the margin stays the scan's."""
        cfg = self.config
        if len(self._path) == 0:
            self._v = self._w = 0.0
            return ControlOutput(0.0, 0.0, "idle")
        self._advance(pose)
        gx, gy = self._path[-1]
        dist = math.hypot(gx - pose.x_m, gy - pose.y_m)
        if dist <= cfg.goal_tolerance_m:
            self._final_turn = True
        elif dist > 3.0 * cfg.goal_tolerance_m:
            self._final_turn = False
            self._turn_dir = 0.0
        if self._final_turn:
            if self._goal_heading is None:
                return self._stop("arrived", dist)
            err = wrap_angle(self._goal_heading - pose.theta_rad)
            if abs(err) <= cfg.heading_tolerance_rad:
                return self._stop("arrived", dist)
            if self._turn_dir * err < 0.0:
                # Committed to the long way round (the short one was blocked): keep to it,
                # or the turn dithers between the two directions.
                err = self._turn_dir * (2.0 * math.pi - abs(err))
            target_v, target_w = 0.0, self._turn_rate(err)
            status: Status = "rotating"
        else:
            tx, ty = self._lookahead_point(pose)
            c, s = math.cos(pose.theta_rad), math.sin(pose.theta_rad)
            lx = c * (tx - pose.x_m) + s * (ty - pose.y_m)
            ly = -s * (tx - pose.x_m) + c * (ty - pose.y_m)
            alpha = math.atan2(ly, lx)
            if abs(alpha) > cfg.rotate_above_rad:
                target_v, target_w, status = 0.0, self._turn_rate(alpha), "rotating"
            else:
                d2 = lx * lx + ly * ly
                curvature = 2.0 * ly / d2 if d2 > 1e-9 else 0.0
                speed = cfg.max_linear_mps * min(1.0, max(dist / cfg.slow_radius_m, 0.0))
                speed = max(speed, cfg.min_linear_mps)
                # Slow down in tight curves so the turn rate limit keeps the curvature.
                if abs(curvature) * speed > cfg.max_angular_radps:
                    speed = cfg.max_angular_radps / abs(curvature)
                target_v, target_w, status = speed, curvature * speed, "tracking"
        target_v, target_w = self._track_limits(target_v, target_w)
        v = _approach(self._v, target_v, cfg.max_linear_accel_mps2 * dt_s)
        w = _approach(self._w, target_w, cfg.max_angular_accel_radps2 * dt_s)
        if target_v == 0.0 and self._v > 0.0:
            v = 0.0  # stopping is never limited
        # Ramping v and omega separately may exceed a track's limit for a moment: scale down.
        v, w = self._track_limits(v, w)
        pts = self._scan_in_robot(pose, scan_world)
        mpts = self._scan_in_robot(pose, map_world)
        if mpts.size:
            # Only where the laser does not see (behind the body): in front the scan is the
            # truth, and the map is only as good as the pose (off by decimetres at times).
            # A mapped cell inside the body where it stands now is such an error too (the
            # body is there; a real contact shows in the scan): it must not freeze the robot.
            unseen = (
                np.abs(np.arctan2(mpts[:, 1], mpts[:, 0])) > 0.5 * cfg.laser_fov_rad - cfg.map_overlap_rad
            )
            inside = (np.abs(mpts[:, 0]) <= 0.5 * cfg.length_m) & (np.abs(mpts[:, 1]) <= 0.5 * cfg.width_m)
            mpts = mpts[unseen & ~inside]
        candidates = [(v, w), (0.5 * v, w)]
        if v > 0.0 and w != 0.0:
            # Straight on, when the curve toward the path would sweep a front corner into
            # something beside it (a door frame passed close): pursuit recovers the path.
            candidates.append((0.5 * v, 0.0))
        if abs(target_w) > 0.05:
            turn = w if abs(w) > 1e-6 else target_w
            candidates.append((0.0, turn))  # turning toward the path is still progress
            if self._final_turn and self._turn_dir == 0.0:
                candidates.append((0.0, -turn))  # the goal heading the other way round
        if self._backing_m > 0.0:
            candidates = [(-cfg.backoff_mps, 0.0)]  # finishing a back-off for room
        elif self._inside_margin(pts):
            candidates.append((-cfg.backoff_mps, 0.0))  # something is already too close
        if self._final_turn:
            # No room to turn on (once a direction is chosen, flipping it only spins the body
            # round and round): creep along the body's axis away from the nearest obstacle for
            # room, then turn again. The hysteresis keeps it within 3 tolerances of the goal.
            near = np.concatenate((pts, mpts)) if mpts.size else pts
            ahead = bool(near.size) and float(near[np.argmin(np.hypot(near[:, 0], near[:, 1])), 0]) > 0.0
            away = -cfg.backoff_mps if ahead else cfg.backoff_mps
            candidates += [(away, 0.0)]
        if dist <= 3.0 * cfg.goal_tolerance_m:
            # At the goal, last resort: back off ``backoff_m`` (an obstacle just outside the
            # margin at a front corner blocks the last bit and the turn alike). Elsewhere a
            # blocked path is reported as blocked (the navigator replans round it).
            candidates.append((-cfg.backoff_mps, 0.0))
        for k, (cand_v, cand_w) in enumerate(candidates):
            if not self._collides(pts, cand_v, cand_w) and not self._collides(mpts, cand_v, cand_w, 0.0):
                if self._backing_m > 0.0:
                    self._backing_m = max(0.0, self._backing_m - cfg.backoff_mps * dt_s)
                elif k == len(candidates) - 1 and cand_v < 0.0 and len(candidates) > 1:
                    self._backing_m = cfg.backoff_m
                if self._final_turn:
                    self._turn_dir = math.copysign(1.0, cand_w) if cand_v == 0.0 and cand_w != 0.0 else 0.0
                if cand_v != v:
                    status = "tracking" if cand_v != 0.0 else "rotating"
                self._v, self._w = cand_v, cand_w
                out_v, out_w = cand_v, cand_w
                if self.kinematics is not None:
                    out_v, out_w = compensate_slip(cand_v, cand_w, self.kinematics)
                return ControlOutput(out_v, out_w, status, None, dist)
        self._v = self._w = 0.0
        self._backing_m = 0.0
        return ControlOutput(0.0, 0.0, "blocked", "blocked by obstacle", dist)

    # --- helpers --------------------------------------------------------------------------

    def _stop(self, status: Status, dist: float) -> ControlOutput:
        self._v = self._w = 0.0
        return ControlOutput(0.0, 0.0, status, None, dist)

    def _turn_rate(self, err: float) -> float:
        cfg = self.config
        w = cfg.heading_gain * err
        # Slow enough near the target heading to stop within tolerance at the accel limit.
        room = max(abs(err) - 0.5 * cfg.heading_tolerance_rad, 0.0)
        w_stop = math.sqrt(2.0 * cfg.max_angular_accel_radps2 * room)
        lim = min(cfg.max_angular_radps, max(w_stop, 0.15))
        return max(-lim, min(lim, w))

    def _advance(self, pose: Pose2D) -> None:
        """Move the progress index to the nearest path point within a window ahead."""
        p = self._path
        lo = self._index
        hi = min(len(p), lo + 40)
        d = np.hypot(p[lo:hi, 0] - pose.x_m, p[lo:hi, 1] - pose.y_m)
        self._index = lo + int(np.argmin(d))

    def _lookahead_point(self, pose: Pose2D) -> tuple[float, float]:
        cfg = self.config
        target_s = float(self._cum[self._index]) + cfg.lookahead_m
        j = int(np.searchsorted(self._cum, target_s))
        if j >= len(self._path):
            return float(self._path[-1, 0]), float(self._path[-1, 1])
        return float(self._path[j, 0]), float(self._path[j, 1])

    def _track_limits(self, v: float, w: float) -> tuple[float, float]:
        cfg = self.config
        v = max(-cfg.max_linear_mps, min(cfg.max_linear_mps, v))
        w = max(-cfg.max_angular_radps, min(cfg.max_angular_radps, w))
        b = self.kinematics.effective_tread_m if self.kinematics is not None else cfg.width_m
        peak = abs(v) + 0.5 * abs(w) * b
        if peak > cfg.max_track_mps:
            scale = cfg.max_track_mps / peak
            v, w = v * scale, w * scale
        return v, w

    @staticmethod
    def _scan_in_robot(pose: Pose2D, scan_world: npt.ArrayLike | None) -> PointArray:
        if scan_world is None:
            return np.zeros((0, 2))
        pts = np.asarray(scan_world, dtype=np.float64).reshape(-1, 2)
        c, s = math.cos(pose.theta_rad), math.sin(pose.theta_rad)
        dx, dy = pts[:, 0] - pose.x_m, pts[:, 1] - pose.y_m
        local = np.column_stack((c * dx + s * dy, -s * dx + c * dy))
        # Only points within reach of the body over the horizon matter.
        reach = 0.5 * math.hypot(1.0, 0.5) + 1.0
        keep = np.abs(local[:, 0]) + np.abs(local[:, 1]) < 2.0 * reach
        result: PointArray = local[keep]
        return result

    def _inside_margin(self, pts: PointArray) -> bool:
        cfg = self.config
        return footprint_hits(
            pts, 0.0, 0.0, 0.0, 0.5 * cfg.length_m + cfg.margin_m, 0.5 * cfg.width_m + cfg.margin_m
        )

    def _collides(self, pts: PointArray, v: float, w: float, margin_m: float | None = None) -> bool:
        if pts.size == 0:
            return False
        cfg = self.config
        margin = cfg.margin_m if margin_m is None else margin_m
        half_l = 0.5 * cfg.length_m + margin
        half_w = 0.5 * cfg.width_m + margin
        stop_s = abs(v) / cfg.max_linear_accel_mps2 if cfg.max_linear_accel_mps2 > 0 else 0.0
        # A slow creep must still see ``min_free_m`` ahead, or it would crawl up to the
        # obstacle ever more slowly instead of reporting it.
        creep_s = min(cfg.min_free_m / abs(v), 10.0) if v != 0.0 else 0.0
        horizon = max(cfg.horizon_s, stop_s + cfg.horizon_step_s, creep_s)
        steps = max(1, math.ceil(horizon / cfg.horizon_step_s))
        x = y = th = 0.0
        inside_now = footprint_hits(pts, 0.0, 0.0, 0.0, half_l, half_w)
        for _ in range(steps):
            dt = cfg.horizon_step_s
            x += v * math.cos(th + 0.5 * w * dt) * dt
            y += v * math.sin(th + 0.5 * w * dt) * dt
            th += w * dt
            if footprint_hits(pts, x, y, th, half_l, half_w):
                # A point already inside the margin band must not freeze the robot: allow
                # motions that do not bring the body any closer to the points inside it.
                if inside_now and _moves_away(pts, half_l, half_w, x, y, th):
                    continue
                return True
        return False


def _moves_away(pts: PointArray, half_l: float, half_w: float, x: float, y: float, th: float) -> bool:
    """True when the rolled-forward body holds no more points, deeper, than the current one."""

    def depth(px: PointArray, qx: float, qy: float, qth: float) -> float:
        c, s = math.cos(qth), math.sin(qth)
        dx, dy = px[:, 0] - qx, px[:, 1] - qy
        lx, ly = np.abs(c * dx + s * dy), np.abs(-s * dx + c * dy)
        inside = (lx <= half_l) & (ly <= half_w)
        if not inside.any():
            return 0.0
        return float(np.max(np.minimum(half_l - lx[inside], half_w - ly[inside])))

    return depth(pts, x, y, th) <= depth(pts, 0.0, 0.0, 0.0) + 1e-9
