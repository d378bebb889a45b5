"""The file that keeps submaps and pose graph beside a saved map (``slam.npz``).

One npz (numpy's zip of ``.npy`` arrays, read with ``allow_pickle=False``) holding
``mapping.submap_store``'s submaps, ``mapping.scanmatch.graph_store``'s graph (when the pose
source has one) and ``slam_meta``: the format, the anchoring generation the graph's
submaps carry, and the version and CRC-32 of the map it was saved with. The map itself stays
in its own ``map.npz`` (``mapping.mapfiles.save_npz``); the digest ties the two together, so
a pair from two different saves (a kill between the two renames) is recognised on load and
the submaps are not composed over a map they do not belong to.

Writes are atomic (``mapping.mapfiles.atomic_write``). Reads check the file size, the
number of members and every member's declared size before inflating anything, then
validate every array (``MapFileError`` for anything wrong).
"""

from __future__ import annotations

import json
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mapping import submap_store
from mapping.errors import MapFileError
from mapping.grid import OccupancyGrid
from mapping.mapfiles import atomic_write
from mapping.scanmatch import graph_store
from mapping.scanmatch.graph_store import GraphState
from mapping.submap_store import MAX_SUBMAPS, SubmapsState

FORMAT = "amr-console-slam-1"
#: Limits on load: the file on disk, and all its arrays inflated.
MAX_FILE_BYTES = 1 << 30
MAX_INFLATED_BYTES = 2 << 30
MAX_MEMBERS = 2 * MAX_SUBMAPS + 64


@dataclass(frozen=True, slots=True)
class SlamState:
    """Submaps and graph of one save, and the map (version, CRC-32) they belong to."""

    map_version: int
    map_crc32: int
    generation: int
    submaps: SubmapsState
    graph: GraphState | None

    def equals(self, other: SlamState) -> bool:
        same_graph = (self.graph is None and other.graph is None) or (
            self.graph is not None and other.graph is not None and self.graph.equals(other.graph)
        )
        return (
            (self.map_version, self.map_crc32, self.generation)
            == (other.map_version, other.map_crc32, other.generation)
            and same_graph
            and self.submaps.equals(other.submaps)
        )


def map_crc32(grid: OccupancyGrid) -> int:
    """CRC-32 of the map's log-odds and observed mask (what ``save_npz`` stores)."""
    crc = zlib.crc32(np.ascontiguousarray(grid.logodds).tobytes())
    return zlib.crc32(np.ascontiguousarray(grid.known_mask()).tobytes(), crc)


def to_arrays(state: SlamState) -> dict[str, np.ndarray]:
    meta = {
        "format": FORMAT,
        "map_version": state.map_version,
        "map_crc32": state.map_crc32,
        "generation": state.generation,
        "graph": state.graph is not None,
    }
    out = {"slam_meta": np.array(json.dumps(meta)), **submap_store.to_arrays(state.submaps)}
    if state.graph is not None:
        out.update(graph_store.to_arrays(state.graph))
    return out


def from_arrays(arrays: dict[str, np.ndarray]) -> SlamState:
    if "slam_meta" not in arrays:
        raise MapFileError("not a slam file (no slam_meta)")
    try:
        meta = json.loads(str(arrays["slam_meta"]))
    except ValueError as exc:
        raise MapFileError(f"unreadable slam_meta ({exc})") from exc
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise MapFileError(f"not an {FORMAT} file")
    ints = []
    for key in ("map_version", "map_crc32", "generation"):
        v = meta.get(key)
        if not isinstance(v, int) or isinstance(v, bool) or abs(v) > 2**62:
            raise MapFileError(f"slam_meta: {key} must be an integer, got {v!r}")
        ints.append(v)
    has_graph = meta.get("graph")
    if not isinstance(has_graph, bool):
        raise MapFileError("slam_meta: graph must be true or false")
    submaps = submap_store.from_arrays(arrays)
    graph = graph_store.from_arrays(arrays) if has_graph else None
    if graph is not None:
        n = len(graph)
        for r in submaps.records:
            if r.key[0] == ints[2] and not 0 <= r.key[1] < n:
                raise MapFileError(f"submap {r.key} hangs on a node the graph of {n} nodes lacks")
    return SlamState(ints[0], ints[1], ints[2], submaps, graph)


def save_slam(path: str | Path, state: SlamState, compress: bool = True) -> None:
    """Write ``state`` to ``path`` atomically."""
    arrays = to_arrays(state)
    if compress:
        atomic_write(path, lambda f: np.savez_compressed(f, **arrays))  # type: ignore[arg-type]
    else:
        atomic_write(path, lambda f: np.savez(f, **arrays))  # type: ignore[arg-type]


def load_slam(path: str | Path) -> SlamState:
    """Read a :func:`save_slam` file.

    Raises:
        MapFileError: unreadable, past a size limit, or inconsistent; says which.
    """
    path = Path(path)
    try:
        size = path.stat().st_size
        if size > MAX_FILE_BYTES:
            raise MapFileError(f"{size} bytes exceed the limit of {MAX_FILE_BYTES}")
        with np.load(path, allow_pickle=False) as z:
            infos = z.zip.infolist()
            if len(infos) > MAX_MEMBERS:
                raise MapFileError(f"{len(infos)} arrays exceed the limit of {MAX_MEMBERS}")
            inflated = sum(i.file_size for i in infos)
            if inflated > MAX_INFLATED_BYTES:
                raise MapFileError(f"{inflated} inflated bytes exceed the limit of {MAX_INFLATED_BYTES}")
            arrays = {name: z[name] for name in z.files}
    except MapFileError:
        raise
    except Exception as exc:
        # zip, zlib, numpy's header parser: all mean "not readable" here.
        raise MapFileError(f"not a readable npz ({type(exc).__name__}: {exc})") from exc
    return from_arrays(arrays)
