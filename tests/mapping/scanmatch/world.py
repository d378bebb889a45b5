"""Synthetic worlds for the scan-matching tests: line segments and an exact ray caster."""

from __future__ import annotations

import itertools
import math

import numpy as np

from mapping.types import FloatArray, Pose2D

Segments = FloatArray  # (M, 4): x0, y0, x1, y1 in metres


def room_world() -> Segments:
    """A 10 m x 8 m room with an L-shaped inner wall and two pillars: no symmetry."""
    segs = [
        (0, 0, 10, 0),
        (10, 0, 10, 8),
        (10, 8, 0, 8),
        (0, 8, 0, 0),
        (3, 2, 6, 2),
        (6, 2, 6, 4.5),
        (7.5, 6, 8.3, 6),
        (8.3, 6, 8.3, 6.6),
        (8.3, 6.6, 7.5, 6.6),
        (7.5, 6.6, 7.5, 6),
        (1.5, 5.5, 2.0, 6.2),
    ]
    return np.asarray(segs, dtype=np.float64)


def corridor_world(length_m: float = 60.0, width_m: float = 2.0) -> Segments:
    """Two long parallel walls along x: a featureless corridor (ends out of laser range)."""
    h = width_m / 2.0
    return np.asarray([(-length_m / 2, -h, length_m / 2, -h), (-length_m / 2, h, length_m / 2, h)])


def cast(segments: Segments, pose: Pose2D, angles_rad: FloatArray, max_range_m: float) -> FloatArray:
    """Exact ranges from ``pose`` (the sensor pose) along ``angles_rad``; inf = no hit."""
    dx = np.cos(pose.theta_rad + angles_rad)[:, None]
    dy = np.sin(pose.theta_rad + angles_rad)[:, None]
    x0, y0, x1, y1 = (segments[:, k][None, :] for k in range(4))
    ex, ey = x1 - x0, y1 - y0
    wx, wy = x0 - pose.x_m, y0 - pose.y_m
    den = dx * ey - dy * ex
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        t = (wx * ey - wy * ex) / den
        u = (wx * dy - wy * dx) / den
    ok = (np.abs(den) > 1e-12) & (t > 0) & (u >= 0) & (u <= 1)
    t = np.where(ok, t, np.inf)
    r = t.min(axis=1)
    r[r > max_range_m] = np.inf
    return np.asarray(r, dtype=np.float64)


def scan_points(
    segments: Segments,
    pose: Pose2D,
    n_beams: int = 361,
    fov_rad: float = math.pi,
    max_range_m: float = 20.0,
    noise_m: float = 0.0,
    rng: np.random.Generator | None = None,
) -> FloatArray:
    """Robot-frame hit points (N, 2) of a laser at the robot centre."""
    angles = np.linspace(-fov_rad / 2, fov_rad / 2, n_beams)
    r = cast(segments, pose, angles, max_range_m)
    hit = np.isfinite(r)
    if noise_m > 0.0 and rng is not None:
        r = r + rng.normal(0.0, noise_m, r.shape)
    return np.stack([r[hit] * np.cos(angles[hit]), r[hit] * np.sin(angles[hit])], axis=1)


#: Free points of ``room_world`` and the straight legs between them (clear of every wall).
_WALK_POINTS = [
    (1.2, 1.2), (8.8, 1.2), (8.8, 5.2), (6.8, 5.2), (4.0, 7.2), (1.0, 7.0),
    (1.0, 4.0), (2.5, 3.0), (5.0, 3.0), (4.5, 5.2), (7.0, 1.2), (3.0, 1.2),
]  # fmt: skip
_WALK_LEGS = {
    0: [1, 6, 11], 1: [0, 2, 10], 2: [1, 3], 3: [2, 4, 9], 4: [3, 5], 5: [4, 6],
    6: [0, 5, 7], 7: [6, 8], 8: [7, 9], 9: [8, 3], 10: [1, 11], 11: [0, 10],
}  # fmt: skip


def turning_walk(n: int, seed: int = 3) -> list[Pose2D]:
    """``n`` poses of a random walk in ``room_world``: straight legs at 0.1 m a scan between
    random neighbouring points, and a turn in place (8 deg a scan, a third of the time with
    an extra full turn) to each new leg's heading, so every place is seen at many headings."""
    rng = np.random.default_rng(seed)
    i, heading = 0, 0.0
    out: list[Pose2D] = []
    while len(out) < n:
        j = int(rng.choice(_WALK_LEGS[i]))
        (x0, y0), (x1, y1) = _WALK_POINTS[i], _WALK_POINTS[j]
        target = math.atan2(y1 - y0, x1 - x0)
        turn = (target - heading + math.pi) % (2 * math.pi) - math.pi
        if rng.random() < 0.3:
            turn += math.copysign(2 * math.pi, turn)
        steps = max(1, int(abs(turn) / math.radians(8.0)))
        out += [Pose2D(x0, y0, heading + turn * k / steps) for k in range(1, steps + 1)]
        m = max(1, round(math.hypot(x1 - x0, y1 - y0) / 0.1))
        out += [Pose2D(x0 + k / m * (x1 - x0), y0 + k / m * (y1 - y0), target) for k in range(1, m + 1)]
        i, heading = j, target
    return [Pose2D(p.x_m, p.y_m, (p.theta_rad + math.pi) % (2 * math.pi) - math.pi) for p in out[:n]]


def room_lap() -> list[Pose2D]:
    """One loop around the inner wall of ``room_world``, 0.1 m per scan."""
    waypoints = [(1.5, 1.0), (8.5, 1.0), (8.5, 5.0), (4.0, 7.0), (1.0, 4.0), (1.5, 1.0)]
    poses: list[Pose2D] = []
    for (x0, y0), (x1, y1) in itertools.pairwise(waypoints):
        heading = math.atan2(y1 - y0, x1 - x0)
        n = max(1, round(math.hypot(x1 - x0, y1 - y0) / 0.1))
        poses += [Pose2D(x0 + k / n * (x1 - x0), y0 + k / n * (y1 - y0), heading) for k in range(n)]
    return poses
