"""The relations metric of Kuemmerle et al. 2009 ("On measuring the accuracy of SLAM algorithms").

The ground truth is a set of relations: the relative motion delta*_ij from the robot pose
at t_i to the pose at t_j, in the frame of the first. For an estimated trajectory the
relative motion is delta_ij = x_i^-1 x_j, and each relation's error is
e_ij = delta*_ij^-1 delta_ij (delta_ij "minus" delta*_ij). Its translational part is
|t(e_ij)| in metres, its rotational part |angle(e_ij)|. The metric reports the mean and the
(population) standard deviation of the absolute errors and of the squared errors, the
rotational ones in degrees, and how many relations matched a pose of the trajectory at
both stamps (within ``tolerance_ns``).

The ``.relations`` format: ``t1 t2 x y z roll pitch yaw`` per line, ``#`` comments.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mapping.errors import LogFormatError
from mapping.logs.events import seconds_text_to_ns
from mapping.trajectory import text_rows
from mapping.types import Pose2D, wrap_angle

#: Default stamp tolerance: the benchmark's endpoints equal scan stamps to within a few us.
DEFAULT_TOLERANCE_NS = 1_000_000


@dataclass(frozen=True, slots=True)
class Relation:
    """Reference relative pose from the pose at ``t1_ns`` to the one at ``t2_ns``."""

    t1_ns: int
    t2_ns: int
    delta: Pose2D


@dataclass(frozen=True, slots=True)
class RelationsMetrics:
    """Mean/std of absolute and squared errors; NaN when no relation matched."""

    trans_abs_mean_m: float
    trans_abs_std_m: float
    trans_sq_mean_m2: float
    trans_sq_std_m2: float
    rot_abs_mean_deg: float
    rot_abs_std_deg: float
    rot_sq_mean_deg2: float
    rot_sq_std_deg2: float
    matched: int
    total: int

    def to_json_dict(self) -> dict[str, Any]:
        """A JSON-safe dict (NaN -> None)."""
        return {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in asdict(self).items()}


def read_relations(path: str | Path) -> list[Relation]:
    """Read a Freiburg ``.relations`` file.

    Raises:
        LogFormatError: a malformed line (names the file and the line).
    """
    relations: list[Relation] = []
    for where, tokens in text_rows(path, 8, "t1 t2 x y z roll pitch yaw"):
        try:
            t1, t2 = seconds_text_to_ns(tokens[0]), seconds_text_to_ns(tokens[1])
            x, y, _, _, _, yaw = (float(t) for t in tokens[2:])
        except ValueError as exc:
            raise LogFormatError(f"{where}: not a number ({exc})") from exc
        if not all(math.isfinite(v) for v in (x, y, yaw)):
            raise LogFormatError(f"{where}: non-finite value")
        relations.append(Relation(t1, t2, Pose2D(x, y, yaw)))
    return relations


class _PoseLookup:
    """Nearest-stamp lookup in a trajectory."""

    def __init__(self, trajectory: list[tuple[int, Pose2D]]) -> None:
        ordered = sorted(trajectory, key=lambda item: item[0])
        self._stamps = [s for s, _ in ordered]
        self._poses = [p for _, p in ordered]

    def find(self, stamp_ns: int, tolerance_ns: int) -> Pose2D | None:
        i = bisect.bisect_left(self._stamps, stamp_ns)
        best: int | None = None
        for j in (i - 1, i):
            if 0 <= j < len(self._stamps) and (
                best is None or abs(self._stamps[j] - stamp_ns) < abs(self._stamps[best] - stamp_ns)
            ):
                best = j
        if best is None or abs(self._stamps[best] - stamp_ns) > tolerance_ns:
            return None
        return self._poses[best]


def relation_errors(
    trajectory: list[tuple[int, Pose2D]],
    relations: list[Relation],
    tolerance_ns: int = DEFAULT_TOLERANCE_NS,
) -> tuple[np.ndarray, np.ndarray]:
    """Per matched relation: translational error (m) and rotational error (rad, absolute)."""
    lookup = _PoseLookup(trajectory)
    trans: list[float] = []
    rot: list[float] = []
    for rel in relations:
        a = lookup.find(rel.t1_ns, tolerance_ns)
        b = lookup.find(rel.t2_ns, tolerance_ns)
        if a is None or b is None:
            continue
        estimate = b.relative_to(a)
        error = estimate.relative_to(rel.delta)
        trans.append(math.hypot(error.x_m, error.y_m))
        rot.append(abs(wrap_angle(error.theta_rad)))
    return np.asarray(trans, dtype=np.float64), np.asarray(rot, dtype=np.float64)


def evaluate_relations(
    trajectory: list[tuple[int, Pose2D]],
    relations: list[Relation],
    tolerance_ns: int = DEFAULT_TOLERANCE_NS,
) -> RelationsMetrics:
    """Compute the relations metric of ``trajectory`` against ``relations``."""
    trans, rot_rad = relation_errors(trajectory, relations, tolerance_ns)
    rot = np.degrees(rot_rad)

    def stats(values: np.ndarray) -> tuple[float, float]:
        if values.size == 0:
            return math.nan, math.nan
        return float(values.mean()), float(values.std())

    ta, tas = stats(trans)
    ts, tss = stats(trans**2)
    ra, ras = stats(rot)
    rs, rss = stats(rot**2)
    return RelationsMetrics(ta, tas, ts, tss, ra, ras, rs, rss, int(trans.size), len(relations))
