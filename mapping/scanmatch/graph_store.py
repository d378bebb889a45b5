"""The pose graph of a :class:`~mapping.scanmatch.graph_slam.GraphSlam` as plain arrays.

What a restart needs to go on closing loops into the old map: the nodes (keyframe poses),
every edge (odometry and loop-closure constraints: relative pose, information matrix and the
robust flag that gives closures their Cauchy weight; the kernel's scale), the keyframes'
scan points (the loop search and the local map match against them), their reach and path
length (the loop gate), each scan's keyframe-relative pose (``optimized_trajectory``) and
the counters. The live tracking state (the last odometry, the local map) is not kept: after
a restart the robot is re-localized first and tracking starts again from there
(:func:`resume`).

Sans-I/O: :func:`snapshot` copies the state (call it on the thread that steps the graph),
:func:`to_arrays` / :func:`from_arrays` turn it into named arrays and back (the caller
stores them, e.g. in an npz), validating everything, so a damaged file gives a
:class:`~mapping.errors.MapFileError` and never a graph that fails later.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from mapping.errors import MapFileError
from mapping.scanmatch.config import ScanMatchConfig
from mapping.scanmatch.graph_slam import GraphSlam
from mapping.scanmatch.posegraph import Edge, PoseGraph
from mapping.types import FloatArray, Pose2D

IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

#: Upper bounds checked on load (a file past them is refused, not allocated).
MAX_NODES = 1_000_000
MAX_EDGES = 4_000_000
MAX_POINTS = 50_000_000
MAX_SCANS = 20_000_000

PREFIX = "graph_"


@dataclass(frozen=True, slots=True)
class GraphState:
    """A copy of a graph's persistent state (see the module docstring). Row i of ``poses``
    (x_m, y_m, theta_rad) is node i; keyframe i's points are
    ``points[offsets[i]:offsets[i + 1]]`` (robot frame)."""

    poses: FloatArray
    edge_ij: IntArray
    edge_z: FloatArray
    edge_info: FloatArray
    edge_robust: BoolArray
    cauchy_scale: float
    points: FloatArray
    offsets: IntArray
    radius_m: FloatArray
    path_m: FloatArray
    scan_stamp_ns: IntArray
    scan_keyframe: IntArray
    scan_rel: FloatArray
    path_at_close_m: float
    loops_closed: int
    loops_tried: int
    keyframes_merged: int
    last_close_kf: int
    last_loop_try: int

    def __len__(self) -> int:
        return int(self.poses.shape[0])

    def equals(self, other: GraphState) -> bool:
        """Exactly the same state (every array bit for bit, every counter)."""
        for name in self.__slots__:
            a, b = getattr(self, name), getattr(other, name)
            if isinstance(a, np.ndarray):
                if a.dtype != b.dtype or a.shape != b.shape or not np.array_equal(a, b):
                    return False
            elif a != b:
                return False
        return True


def snapshot(slam: GraphSlam) -> GraphState:
    """Copy ``slam``'s persistent state (on the thread that steps it)."""
    g = slam.graph
    edges = g.edges
    m = len(edges)
    pts = slam._kf_points
    sizes = np.fromiter((p.shape[0] for p in pts), np.int64, len(pts))
    offsets = np.zeros(len(pts) + 1, np.int64)
    np.cumsum(sizes, out=offsets[1:])
    scan_stamps, scan_kf, scan_rel = slam._scans.rows()
    return GraphState(
        poses=g.poses_array().copy(),
        edge_ij=np.array([(e.i, e.j) for e in edges], dtype=np.int64).reshape(m, 2),
        edge_z=np.array([(e.z.x_m, e.z.y_m, e.z.theta_rad) for e in edges], dtype=np.float64).reshape(m, 3),
        edge_info=np.array([np.asarray(e.info, dtype=np.float64) for e in edges]).reshape(m, 3, 3),
        edge_robust=np.fromiter((e.robust for e in edges), np.bool_, m),
        cauchy_scale=float(g.cauchy_scale),
        points=np.concatenate(pts).reshape(-1, 2).astype(np.float64) if pts else np.zeros((0, 2)),
        offsets=offsets,
        radius_m=np.array(slam._kf_radius[: len(g)], dtype=np.float64),
        path_m=np.asarray(slam._kf_path_m, dtype=np.float64).reshape(-1),
        scan_stamp_ns=scan_stamps.copy(),
        scan_keyframe=scan_kf.astype(np.int64),
        scan_rel=scan_rel.copy(),
        path_at_close_m=float(slam._path_at_close_m),
        loops_closed=int(slam.loops_closed),
        loops_tried=int(slam.loops_tried),
        keyframes_merged=int(slam.keyframes_merged),
        last_close_kf=int(slam._last_close_kf),
        last_loop_try=int(slam._last_loop_try),
    )


_ARRAYS = (
    "poses",
    "edge_ij",
    "edge_z",
    "edge_info",
    "edge_robust",
    "points",
    "offsets",
    "radius_m",
    "path_m",
    "scan_stamp_ns",
    "scan_keyframe",
    "scan_rel",
)
_SCALARS = (
    "cauchy_scale",
    "path_at_close_m",
    "loops_closed",
    "loops_tried",
    "keyframes_merged",
    "last_close_kf",
    "last_loop_try",
)
#: dtype kind and trailing shape of each array (None: the length, checked below)
_LAYOUT: dict[str, tuple[str, tuple[int, ...]]] = {
    "poses": ("f", (3,)),
    "edge_ij": ("i", (2,)),
    "edge_z": ("f", (3,)),
    "edge_info": ("f", (3, 3)),
    "edge_robust": ("b", ()),
    "points": ("f", (2,)),
    "offsets": ("i", ()),
    "radius_m": ("f", ()),
    "path_m": ("f", ()),
    "scan_stamp_ns": ("i", ()),
    "scan_keyframe": ("i", ()),
    "scan_rel": ("f", (3,)),
}


def to_arrays(state: GraphState) -> dict[str, np.ndarray]:
    """Named arrays (``graph_*``) holding ``state``; the scalars go in ``graph_meta`` (JSON)."""
    out: dict[str, np.ndarray] = {PREFIX + name: getattr(state, name) for name in _ARRAYS}
    meta = {name: getattr(state, name) for name in _SCALARS}
    out[PREFIX + "meta"] = np.array(json.dumps(meta))
    return out


def array_names() -> list[str]:
    """The array names :func:`to_arrays` writes."""
    return [PREFIX + n for n in (*_ARRAYS, "meta")]


def _int(meta: dict[str, object], key: str) -> int:
    v = meta.get(key)
    if not isinstance(v, int) or isinstance(v, bool) or abs(v) > 2**62:
        raise MapFileError(f"graph: {key} must be an integer, got {v!r}")
    return v


def _float(meta: dict[str, object], key: str) -> float:
    v = meta.get(key)
    if not isinstance(v, int | float) or isinstance(v, bool) or not math.isfinite(float(v)):
        raise MapFileError(f"graph: {key} must be a finite number, got {v!r}")
    return float(v)


def from_arrays(arrays: dict[str, np.ndarray]) -> GraphState:
    """The state :func:`to_arrays` wrote; raises MapFileError on anything inconsistent
    (missing or misshapen arrays, non-finite values, edges or scans naming missing nodes,
    offsets that do not index the points, sizes past the ``MAX_*`` limits)."""
    missing = sorted(set(array_names()) - set(arrays))
    if missing:
        raise MapFileError(f"graph: missing arrays {missing}")
    try:
        meta = json.loads(str(arrays[PREFIX + "meta"]))
    except ValueError as exc:
        raise MapFileError(f"graph: unreadable metadata ({exc})") from exc
    if not isinstance(meta, dict):
        raise MapFileError("graph: metadata is not an object")
    got: dict[str, np.ndarray] = {}
    for name in _ARRAYS:
        a = arrays[PREFIX + name]
        kind, tail = _LAYOUT[name]
        if a.dtype.kind != kind or a.ndim != 1 + len(tail) or a.shape[1:] != tail:
            raise MapFileError(f"graph: {name} has dtype {a.dtype} and shape {a.shape}")
        if kind == "f" and not np.all(np.isfinite(a)):
            raise MapFileError(f"graph: {name} holds non-finite values")
        got[name] = np.ascontiguousarray(a, dtype={"f": np.float64, "i": np.int64, "b": np.bool_}[kind])
    n = got["poses"].shape[0]
    m = got["edge_ij"].shape[0]
    s = got["scan_stamp_ns"].shape[0]
    if n > MAX_NODES or m > MAX_EDGES or got["points"].shape[0] > MAX_POINTS or s > MAX_SCANS:
        raise MapFileError(f"graph: {n} nodes, {m} edges, {s} scans exceed the limits")
    for name, length in (
        ("edge_z", m),
        ("edge_info", m),
        ("edge_robust", m),
        ("offsets", n + 1),
        ("radius_m", n),
        ("path_m", n),
        ("scan_keyframe", s),
        ("scan_rel", s),
    ):
        if got[name].shape[0] != length:
            raise MapFileError(f"graph: {name} has {got[name].shape[0]} rows, expected {length}")
    ij = got["edge_ij"]
    if m and (ij.min() < 0 or ij.max() >= n or np.any(ij[:, 0] == ij[:, 1])):
        raise MapFileError("graph: an edge does not join two distinct nodes")
    off = got["offsets"]
    if off[0] != 0 or off[-1] != got["points"].shape[0] or np.any(np.diff(off) < 0):
        raise MapFileError("graph: keyframe offsets do not index the points")
    kf = got["scan_keyframe"]
    if s and (kf.min() < 0 or kf.max() >= n):
        raise MapFileError("graph: a scan names a missing keyframe")
    state = GraphState(
        **got,
        cauchy_scale=_float(meta, "cauchy_scale"),
        path_at_close_m=_float(meta, "path_at_close_m"),
        loops_closed=_int(meta, "loops_closed"),
        loops_tried=_int(meta, "loops_tried"),
        keyframes_merged=_int(meta, "keyframes_merged"),
        last_close_kf=_int(meta, "last_close_kf"),
        last_loop_try=_int(meta, "last_loop_try"),
    )
    if state.cauchy_scale <= 0.0:
        raise MapFileError(f"graph: cauchy_scale must be positive, got {state.cauchy_scale}")
    return state


def restore(state: GraphState, config: ScanMatchConfig, keep_trajectory: bool = True) -> GraphSlam:
    """A GraphSlam holding ``state``, waiting for :func:`resume` (its tracking starts from
    nothing: no last odometry, so its next scan takes the pose it is given).
    ``keep_trajectory`` as for ``GraphSlam``; the keyframes' own stamps are not saved, so
    they are the first saved scan on each keyframe (0 when no scans were saved)."""
    slam = GraphSlam(config, keep_trajectory)
    g = PoseGraph(cauchy_scale=state.cauchy_scale)
    for x, y, t in state.poses:
        g.add_node(Pose2D(float(x), float(y), float(t)))
    for (i, j), z, info, robust in zip(
        state.edge_ij, state.edge_z, state.edge_info, state.edge_robust, strict=True
    ):
        g.add_edge(
            Edge(int(i), int(j), Pose2D(float(z[0]), float(z[1]), float(z[2])), info.copy(), bool(robust))
        )
    slam.graph = g
    off = state.offsets
    slam._kf_points = [np.ascontiguousarray(state.points[off[k] : off[k + 1]]) for k in range(len(state))]
    slam._kf_radius = np.array(state.radius_m, dtype=np.float64)
    slam._kf_path_m = [float(p) for p in state.path_m]
    slam._scans.extend(state.scan_stamp_ns, state.scan_keyframe, state.scan_rel)
    kf_stamps = np.zeros(len(state), np.int64)
    seen_kf, first = np.unique(np.asarray(state.scan_keyframe, np.int64), return_index=True)
    inside = (seen_kf >= 0) & (seen_kf < len(state))
    kf_stamps[seen_kf[inside]] = np.asarray(state.scan_stamp_ns, np.int64)[first[inside]]
    slam._kf_stamp_ns = [int(t) for t in kf_stamps]
    slam._path_at_close_m = state.path_at_close_m
    slam.loops_closed = state.loops_closed
    slam.loops_tried = state.loops_tried
    slam.keyframes_merged = state.keyframes_merged
    slam._last_close_kf = state.last_close_kf
    slam._last_loop_try = state.last_loop_try
    return slam


def resume(slam: GraphSlam, pose: Pose2D, sigma_m: float = 0.2, sigma_rad: float = math.radians(5.0)) -> None:
    """Continue a restored graph with the robot at ``pose`` (the localized pose on the map).

    The next scan becomes a keyframe joined to the nearest old node by an edge of the given
    uncertainty (the localization's), so the graph stays connected and a later loop
    closure moves the old nodes too. The local map is the keyframes nearest that node, so
    tracking starts on the old map where the robot is.
    """
    if len(slam.graph) == 0:
        return
    poses = slam.graph.poses_array()
    nearest = int(np.argmin(np.hypot(poses[:, 0] - pose.x_m, poses[:, 1] - pose.y_m)))
    slam._pose = pose
    slam._last_odom = None
    slam._last_motion = None
    slam._odom_frozen = False
    slam._anchor = nearest
    slam._revisiting = True
    slam._rebuild_local()
    # The join edge's covariance, rotated into the old node's frame like a tracked motion's;
    # _add_keyframe adds the edge floor and uses it for the edge nearest -> new keyframe.
    slam._since_kf_cov = np.diag([sigma_m**2, sigma_m**2, sigma_rad**2])
