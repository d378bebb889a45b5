"""A synthetic room for the submap tests: walls as segments, an exact ray caster, and a
loop trajectory whose estimate carries a known, piecewise-constant pose error."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from mapping.types import Beams, Pose2D

# Room 10 m x 8 m centred on the origin, with a 1 m square pillar at its centre; shifted
# off the cell lattice, so no wall lies on a cell boundary (where the last bit of a
# coordinate decides the cell).
_SHIFT = np.array([0.013, 0.021, 0.013, 0.021])
SEGMENTS = _SHIFT + np.array(
    [
        (-5.0, -4.0, 5.0, -4.0),
        (5.0, -4.0, 5.0, 4.0),
        (5.0, 4.0, -5.0, 4.0),
        (-5.0, 4.0, -5.0, -4.0),
        (-0.5, -0.5, 0.5, -0.5),
        (0.5, -0.5, 0.5, 0.5),
        (0.5, 0.5, -0.5, 0.5),
        (-0.5, 0.5, -0.5, -0.5),
    ]
)
ANGLES = np.radians(np.arange(-135.0, 135.5, 0.5))


def cast(pose: Pose2D, stamp_ns: int = 0) -> Beams:
    """An exact scan from laser pose ``pose``: every beam hits the nearest segment."""
    a = pose.theta_rad + ANGLES
    dx, dy = np.cos(a), np.sin(a)
    best = np.full(a.shape, np.inf)
    for x0, y0, x1, y1 in SEGMENTS:
        ex, ey = x1 - x0, y1 - y0
        den = dx * ey - dy * ex
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((x0 - pose.x_m) * ey - (y0 - pose.y_m) * ex) / den
            u = ((x0 - pose.x_m) * dy - (y0 - pose.y_m) * dx) / den
        ok = (np.abs(den) > 1e-12) & (t > 0) & (u >= 0) & (u <= 1)
        best = np.where(ok & (t < best), t, best)
    hit = np.isfinite(best)
    ranges = np.where(hit, best, 12.0)
    return Beams(stamp_ns, ANGLES.copy(), ranges, hit)


def wall_distance(xs: npt.NDArray[np.float64], ys: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """Distance of each point to the nearest wall segment."""
    best = np.full(xs.shape, np.inf)
    for x0, y0, x1, y1 in SEGMENTS:
        ex, ey = x1 - x0, y1 - y0
        t = np.clip(((xs - x0) * ex + (ys - y0) * ey) / (ex * ex + ey * ey), 0.0, 1.0)
        best = np.minimum(best, np.hypot(xs - (x0 + t * ex), ys - (y0 + t * ey)))
    return best


def loop(n_nodes: int = 36, radius_m: float = 2.437) -> list[Pose2D]:
    """True node poses on a circle around the pillar, heading along the circle."""
    out = []
    for k in range(n_nodes + 1):
        phi = 2.0 * math.pi * k / n_nodes
        out.append(
            Pose2D(0.0071 + radius_m * math.cos(phi), 0.0033 + radius_m * math.sin(phi), phi + math.pi / 2)
        )
    return out


def drift(submap_index: int) -> Pose2D:
    """The estimate's error for the nodes of submap ``i``: grows with i, constant inside a
    submap (so each submap is internally consistent, as scan matching keeps it)."""
    return Pose2D(0.05 * submap_index, -0.03 * submap_index, math.radians(0.8) * submap_index)
