"""The submaps of a :class:`~mapping.submaps.SubmapStore` as plain arrays.

Each submap keeps its key ``(generation, node)``, its frame's current world pose, the pose it
is composed at in the global grid, its local log-odds and observed mask (in its own frame),
their origin, its scan count and its frame in its anchor node's frame (``frame_in_node``;
a table written without those three columns is read with the identity: submaps then kept
their cells in the node frame). The active submap is stored like a finished one (its
arrays copied), so the store that comes back has no active submap: the next scan after a
restart starts a new one.

Sans-I/O: :func:`snapshot` copies what is needed (on the thread that integrates),
:func:`to_arrays` / :func:`from_arrays` turn it into named arrays and back, validating every
field (a damaged file gives :class:`~mapping.errors.MapFileError`), :func:`restore` builds
the store.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from mapping.errors import MapFileError
from mapping.grid_config import GridConfig
from mapping.submaps import Submap, SubmapConfig, SubmapKey, SubmapStore
from mapping.types import Pose2D

Float32Array = npt.NDArray[np.float32]
BoolArray = npt.NDArray[np.bool_]

#: Upper bounds checked on load.
MAX_SUBMAPS = 100_000
MAX_SUBMAP_CELLS = 64_000_000
MAX_ABS_M = 1_000_000.0

PREFIX = "submap_"
#: Columns of the ``submap_table`` array, one row per submap.
COLUMNS = (
    "generation",
    "node",
    "x_m",
    "y_m",
    "theta_rad",
    "composed_x_m",
    "composed_y_m",
    "composed_theta_rad",
    "origin_x_m",
    "origin_y_m",
    "scans",
    "frame_x_m",
    "frame_y_m",
    "frame_theta_rad",
)
#: The columns of tables written before ``frame_in_node`` was stored.
_OLD_COLUMNS = len(COLUMNS) - 3


@dataclass(frozen=True, slots=True)
class SubmapRecord:
    """One submap as stored (see the module docstring)."""

    key: SubmapKey
    pose: Pose2D
    composed_pose: Pose2D
    logodds: Float32Array
    known: BoolArray
    origin_x_m: float
    origin_y_m: float
    scans: int
    frame_in_node: Pose2D = field(default_factory=lambda: Pose2D(0.0, 0.0, 0.0))

    def equals(self, other: SubmapRecord) -> bool:
        return (
            self.key == other.key
            and self.pose == other.pose
            and self.frame_in_node == other.frame_in_node
            and self.composed_pose == other.composed_pose
            and (self.origin_x_m, self.origin_y_m, self.scans)
            == (other.origin_x_m, other.origin_y_m, other.scans)
            and self.logodds.dtype == other.logodds.dtype
            and np.array_equal(self.logodds, other.logodds)
            and np.array_equal(self.known, other.known)
        )


@dataclass(frozen=True, slots=True)
class SubmapsState:
    """Every submap of a store (in the store's order), its resolution and reach."""

    resolution_m: float
    reach_m: float
    records: tuple[SubmapRecord, ...]

    def equals(self, other: SubmapsState) -> bool:
        """Exactly the same submaps (every cell bit for bit)."""
        return (
            self.resolution_m == other.resolution_m
            and self.reach_m == other.reach_m
            and len(self.records) == len(other.records)
            and all(a.equals(b) for a, b in zip(self.records, other.records, strict=True))
        )

    def nbytes(self) -> int:
        return sum(r.logodds.nbytes + r.known.nbytes for r in self.records)


def snapshot(store: SubmapStore) -> SubmapsState:
    """Copy ``store`` (on its integrating thread): finished submaps' arrays are immutable
    and shared; the active one's are copied by ``Submap.arrays``."""
    records = []
    for sub in store.submaps.values():
        logodds, known, ox, oy = sub.arrays()
        records.append(
            SubmapRecord(
                sub.key, sub.pose, sub.composed_pose, logodds, known, ox, oy, sub.scans, sub.frame_in_node
            )
        )
    return SubmapsState(store.grid_config.resolution_m, float(store._reach_m), tuple(records))


def to_arrays(state: SubmapsState) -> dict[str, np.ndarray]:
    """Named arrays (``submap_*``): a table row per submap, its cells as ``submap_<i>_l``
    (log-odds) and ``submap_<i>_k`` (observed)."""
    table = np.zeros((len(state.records), len(COLUMNS)), dtype=np.float64)
    out: dict[str, np.ndarray] = {}
    for i, r in enumerate(state.records):
        table[i] = (
            r.key[0],
            r.key[1],
            r.pose.x_m,
            r.pose.y_m,
            r.pose.theta_rad,
            r.composed_pose.x_m,
            r.composed_pose.y_m,
            r.composed_pose.theta_rad,
            r.origin_x_m,
            r.origin_y_m,
            r.scans,
            r.frame_in_node.x_m,
            r.frame_in_node.y_m,
            r.frame_in_node.theta_rad,
        )
        out[f"{PREFIX}{i}_l"] = r.logodds
        out[f"{PREFIX}{i}_k"] = r.known
    out[PREFIX + "table"] = table
    meta = {"resolution_m": state.resolution_m, "reach_m": state.reach_m, "count": len(state.records)}
    out[PREFIX + "meta"] = np.array(json.dumps(meta))
    return out


def _exact_int(v: float, what: str) -> int:
    if not (math.isfinite(v) and v == math.floor(v) and abs(v) < 2**52):
        raise MapFileError(f"submaps: {what} must be an integer, got {v!r}")
    return int(v)


def from_arrays(arrays: dict[str, np.ndarray]) -> SubmapsState:
    """The state :func:`to_arrays` wrote; MapFileError on anything inconsistent."""
    for name in ("table", "meta"):
        if PREFIX + name not in arrays:
            raise MapFileError(f"submaps: missing array {PREFIX + name}")
    try:
        meta = json.loads(str(arrays[PREFIX + "meta"]))
        resolution = float(meta["resolution_m"])
        reach = float(meta["reach_m"])
        count = int(meta["count"])
    except (ValueError, KeyError, TypeError) as exc:
        raise MapFileError(f"submaps: unreadable metadata ({exc})") from exc
    if not (math.isfinite(resolution) and resolution > 0.0) or not (math.isfinite(reach) and reach >= 0.0):
        raise MapFileError(f"submaps: resolution {resolution} or reach {reach} out of range")
    table = arrays[PREFIX + "table"]
    widths = ((count, len(COLUMNS)), (count, _OLD_COLUMNS))
    if not 0 <= count <= MAX_SUBMAPS or table.dtype.kind != "f" or table.shape not in widths:
        raise MapFileError(f"submaps: table of shape {table.shape} for {count} submaps")
    if not np.all(np.isfinite(table)) or np.any(np.abs(table) > MAX_ABS_M):
        raise MapFileError("submaps: table holds values out of range")
    records = []
    seen: set[SubmapKey] = set()
    cells = 0
    for i in range(count):
        row = [float(v) for v in table[i]]
        key = (_exact_int(row[0], "generation"), _exact_int(row[1], "node"))
        if key in seen:
            raise MapFileError(f"submaps: key {key} appears twice")
        seen.add(key)
        try:
            logodds, known = arrays[f"{PREFIX}{i}_l"], arrays[f"{PREFIX}{i}_k"]
        except KeyError as exc:
            raise MapFileError(f"submaps: cells of submap {i} missing") from exc
        if logodds.dtype != np.float32 or known.dtype != np.bool_ or logodds.ndim != 2:
            raise MapFileError(f"submaps: submap {i} has cells of {logodds.dtype}/{known.dtype}")
        if logodds.shape != known.shape or logodds.size == 0:
            raise MapFileError(f"submaps: submap {i} log-odds {logodds.shape} and mask {known.shape}")
        if not np.all(np.isfinite(logodds)):
            raise MapFileError(f"submaps: submap {i} holds non-finite log-odds")
        cells += logodds.size
        if cells > MAX_SUBMAP_CELLS:
            raise MapFileError(f"submaps: more than {MAX_SUBMAP_CELLS} cells")
        records.append(
            SubmapRecord(
                key,
                Pose2D(row[2], row[3], row[4]),
                Pose2D(row[5], row[6], row[7]),
                np.ascontiguousarray(logodds),
                np.ascontiguousarray(known),
                row[8],
                row[9],
                _exact_int(row[10], "scans"),
                Pose2D(row[11], row[12], row[13]) if len(row) > _OLD_COLUMNS else Pose2D(0.0, 0.0, 0.0),
            )
        )
    return SubmapsState(resolution, reach, tuple(records))


def restore(state: SubmapsState, grid_config: GridConfig, config: SubmapConfig | None = None) -> SubmapStore:
    """A store holding ``state``'s submaps (all finished), for a grid of ``grid_config``.

    Raises:
        MapFileError: the submaps' resolution is not the grid's.
    """
    if state.resolution_m != grid_config.resolution_m:
        raise MapFileError(
            f"submaps: resolution {state.resolution_m} m is not the map's {grid_config.resolution_m} m"
        )
    store = SubmapStore(grid_config, config)
    for r in state.records:
        store.submaps[r.key] = Submap(
            r.key,
            r.pose,
            state.resolution_m,
            None,
            r.logodds,
            r.known,
            r.origin_x_m,
            r.origin_y_m,
            composed_pose=r.composed_pose,
            scans=r.scans,
            frame_in_node=r.frame_in_node,
        )
    store._reach_m = state.reach_m
    return store
