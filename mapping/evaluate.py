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

:func:`evaluate_by_length` splits the relations by their length, the time between the two
stamps (``"time"``, seconds) or the path the estimated trajectory drove between them
(``"distance"``, metres): short relations measure the local matching, long ones (a
revisit after a loop) how well the loops were closed.
"""

from __future__ import annotations

import bisect
import itertools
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


def _matched(
    trajectory: list[tuple[int, Pose2D]], relations: list[Relation], tolerance_ns: int
) -> list[tuple[Relation, Pose2D]]:
    """The relations with a pose at both stamps, each with its error ``delta*^-1 delta``."""
    lookup = _PoseLookup(trajectory)
    out: list[tuple[Relation, Pose2D]] = []
    for rel in relations:
        a = lookup.find(rel.t1_ns, tolerance_ns)
        b = lookup.find(rel.t2_ns, tolerance_ns)
        if a is None or b is None:
            continue
        out.append((rel, b.relative_to(a).relative_to(rel.delta)))
    return out


def relation_errors(
    trajectory: list[tuple[int, Pose2D]],
    relations: list[Relation],
    tolerance_ns: int = DEFAULT_TOLERANCE_NS,
) -> tuple[np.ndarray, np.ndarray]:
    """Per matched relation: translational error (m) and rotational error (rad, absolute)."""
    matched = _matched(trajectory, relations, tolerance_ns)
    trans = [math.hypot(e.x_m, e.y_m) for _, e in matched]
    rot = [abs(wrap_angle(e.theta_rad)) for _, e in matched]
    return np.asarray(trans, dtype=np.float64), np.asarray(rot, dtype=np.float64)


def _metrics(trans: np.ndarray, rot_rad: np.ndarray, total: int) -> RelationsMetrics:
    rot = np.degrees(rot_rad)

    def stats(values: np.ndarray) -> tuple[float, float]:
        if values.size == 0:
            return math.nan, math.nan
        return float(values.mean()), float(values.std())

    ta, tas = stats(trans)
    ts, tss = stats(trans**2)
    ra, ras = stats(rot)
    rs, rss = stats(rot**2)
    return RelationsMetrics(ta, tas, ts, tss, ra, ras, rs, rss, int(trans.size), total)


def evaluate_relations(
    trajectory: list[tuple[int, Pose2D]],
    relations: list[Relation],
    tolerance_ns: int = DEFAULT_TOLERANCE_NS,
) -> RelationsMetrics:
    """Compute the relations metric of ``trajectory`` against ``relations``."""
    trans, rot_rad = relation_errors(trajectory, relations, tolerance_ns)
    return _metrics(trans, rot_rad, len(relations))


#: Default bin edges of :func:`evaluate_by_length`: seconds, or metres driven.
DEFAULT_TIME_EDGES_S = (2.0, 10.0, 60.0)
DEFAULT_DISTANCE_EDGES_M = (1.0, 5.0, 20.0)


@dataclass(frozen=True, slots=True)
class LengthBin:
    """The metric over the relations whose length is in ``[low, high)`` (``high`` may be inf)."""

    low: float
    high: float
    metrics: RelationsMetrics

    def to_json_dict(self) -> dict[str, Any]:
        return {
            "low": self.low,
            "high": None if math.isinf(self.high) else self.high,
            **self.metrics.to_json_dict(),
        }


def _path_lengths_m(trajectory: list[tuple[int, Pose2D]]) -> tuple[list[int], np.ndarray]:
    """Sorted stamps and the cumulative path length (m) at each."""
    ordered = sorted(trajectory, key=lambda item: item[0])
    xy = np.array([[p.x_m, p.y_m] for _, p in ordered], dtype=np.float64).reshape(-1, 2)
    steps = np.hypot(*np.diff(xy, axis=0).T) if xy.shape[0] > 1 else np.zeros(0)
    return [s for s, _ in ordered], np.concatenate([[0.0], np.cumsum(steps)])


def evaluate_by_length(
    trajectory: list[tuple[int, Pose2D]],
    relations: list[Relation],
    by: str = "time",
    edges: tuple[float, ...] | None = None,
    tolerance_ns: int = DEFAULT_TOLERANCE_NS,
) -> list[LengthBin]:
    """The relations metric per length bin.

    ``by="time"`` bins by ``t2 - t1`` in seconds; ``by="distance"`` by the path length the
    trajectory drove between the two stamps, in metres. ``edges`` are the inner bin edges
    (ascending, positive); the bins are ``[0, e1), [e1, e2), ..., [e_n, inf)``. A bin's
    ``total`` counts the matched relations in it (relations without poses have no length).

    Raises:
        ValueError: ``by`` is neither, or the edges are not ascending positive numbers.
    """
    if by not in ("time", "distance"):
        raise ValueError(f"by must be 'time' or 'distance', got {by!r}")
    if edges is None:
        edges = DEFAULT_TIME_EDGES_S if by == "time" else DEFAULT_DISTANCE_EDGES_M
    if not all(math.isfinite(e) and e > 0 for e in edges) or list(edges) != sorted(set(edges)):
        raise ValueError(f"bin edges must be ascending positive numbers, got {list(edges)}")
    matched = _matched(trajectory, relations, tolerance_ns)
    if by == "time":
        lengths = np.array([(r.t2_ns - r.t1_ns) * 1e-9 for r, _ in matched], dtype=np.float64)
    else:
        stamps, path = _path_lengths_m(trajectory)

        def at(stamp_ns: int) -> float:
            i = min(bisect.bisect_left(stamps, stamp_ns), len(stamps) - 1)
            if i > 0 and abs(stamps[i - 1] - stamp_ns) < abs(stamps[i] - stamp_ns):
                i -= 1
            return float(path[i])

        lengths = np.array([abs(at(r.t2_ns) - at(r.t1_ns)) for r, _ in matched], dtype=np.float64)
    lengths = np.abs(lengths)
    trans = np.array([math.hypot(e.x_m, e.y_m) for _, e in matched], dtype=np.float64)
    rot = np.array([abs(wrap_angle(e.theta_rad)) for _, e in matched], dtype=np.float64)
    bounds = [0.0, *edges, math.inf]
    out: list[LengthBin] = []
    for low, high in itertools.pairwise(bounds):
        sel = (lengths >= low) & (lengths < high)
        out.append(LengthBin(low, high, _metrics(trans[sel], rot[sel], int(sel.sum()))))
    return out
