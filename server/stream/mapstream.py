"""The streamed map: a version counter, per-tile change versions and cached compressed tiles.

The stream version (``MapStream.version``) is the map version clients see: it increases by
one for every batch of changed tiles (a scan integrated, a revision edited, a map uploaded).
Each tile remembers the version that last changed it, so a reconnecting client that holds
version ``v`` needs exactly the tiles changed after ``v`` (:meth:`MapStream.tiles_since`),
unless the geometry changed since (growth, upload): then it needs a snapshot.

Tiles are compressed once per change, whatever the number of clients; a frame for a client
is assembled from the cached payloads at send time, so a slow client gets the newest
content of every tile it missed. The map revisions layer (``server.maps.revision_layer``,
rasterised once per change) is composited onto every streamed cell. Everything here runs on
the event loop thread, except the whole-map snapshot, which ``prepare_snapshot`` encodes
on a worker thread.
"""

from __future__ import annotations

import asyncio
import math
import struct
import zlib
from collections.abc import Callable, Iterable
from typing import Protocol

import numpy as np
import numpy.typing as npt

from server.maps.revision_layer import NO_EDIT, composite
from server.stream import protocol_binary as pb
from server.stream.protocol import MapInfo

Int8Grid = npt.NDArray[np.int8]
TileKey = tuple[int, int]


class GridLike(Protocol):
    """What the stream reads from ``mapping.grid.OccupancyGrid``."""

    resolution_m: float
    origin_x_m: float
    origin_y_m: float
    width: int
    height: int
    tile_size: int

    def occupancy(self) -> Int8Grid: ...

    def tile_occupancy(self, tc: int, tr: int) -> Int8Grid: ...

    def tile_bounds(self, tc: int, tr: int) -> tuple[int, int, int, int]: ...


Geometry = tuple[float, float, float, int, int]


class Overlay(Protocol):
    """What the stream needs of ``server.maps.revisions.RevisionStore``: the rasterised
    revision layer for a grid geometry (``server.maps.revision_layer``), or None."""

    def layer_cells(self, geometry: Geometry, wait: bool = True) -> Int8Grid | None: ...


_TILE = struct.Struct("<HHIIHHI")
#: A client's delta with at least this many uncached tiles is compressed off the loop.
OFFLOAD_TILES = 64
_HEAD = struct.Struct("<BBHqdddIII")


class MapStream:
    """Versioned, cached view of the live grid for the websocket hub and the downloads.

    Args:
        grid: returns the current grid (it may be replaced by an upload).
        overlay: the revisions store, or None.
        zlib_level: compression level for tiles and snapshots.
    """

    def __init__(
        self, grid: Callable[[], GridLike], overlay: Overlay | None = None, zlib_level: int = 6
    ) -> None:
        self._grid = grid
        self._overlay = overlay
        self._level = zlib_level
        self.version = 1
        self._epoch = 1  # version of the last geometry change
        self._tile_versions: dict[TileKey, int] = {}
        self._cache: dict[TileKey, bytes] = {}
        self._snapshot: tuple[int, MapInfo, bytes] | None = None
        self._encoding: asyncio.Future[tuple[int, MapInfo, bytes]] | None = None
        self._tile_job: asyncio.Future[list[bytes]] | None = None
        # The last MapTiles frame: (version, epoch, tiles) -> bytes, shared by the viewers.
        self._last_frame: tuple[tuple[int, int, tuple[TileKey, ...]], bytes] | None = None
        self.snapshots_encoded = 0
        self.tile_batches_encoded = 0
        g = grid()
        self._geometry = self._geom(g)

    @staticmethod
    def _geom(g: GridLike) -> Geometry:
        return (g.origin_x_m, g.origin_y_m, g.resolution_m, g.width, g.height)

    def geometry(self) -> Geometry:
        """(origin_x_m, origin_y_m, resolution_m, width, height) of the current grid."""
        return self._geom(self._grid())

    # -- changes
    def changed(self, tiles: Iterable[TileKey], grew: bool = False) -> bool:
        """Record a batch of changed tiles; returns True if the geometry changed (snapshot)."""
        g = self._grid()
        geom = self._geom(g)
        if grew or geom != self._geometry:
            self.version += 1
            self._epoch = self.version
            self._geometry = geom
            self._tile_versions.clear()
            self._cache.clear()
            return True
        tiles = list(tiles)
        if not tiles:
            return False
        self.version += 1
        for t in tiles:
            self._tile_versions[t] = self.version
            self._cache.pop(t, None)
        return False

    def tiles_in_bounds(self, bounds: tuple[float, float, float, float]) -> list[TileKey]:
        """Tiles overlapping world bounds ``(x0, y0, x1, y1)`` (clipped to the grid)."""
        g = self._grid()
        x0, y0, x1, y1 = bounds
        ts, res = g.tile_size, g.resolution_m
        c0 = max(0, math.floor((min(x0, x1) - g.origin_x_m) / res))
        c1 = min(g.width - 1, math.floor((max(x0, x1) - g.origin_x_m) / res))
        r0 = max(0, math.floor((min(y0, y1) - g.origin_y_m) / res))
        r1 = min(g.height - 1, math.floor((max(y0, y1) - g.origin_y_m) / res))
        if c1 < c0 or r1 < r0:
            return []
        return [(tc, tr) for tr in range(r0 // ts, r1 // ts + 1) for tc in range(c0 // ts, c1 // ts + 1)]

    def all_tiles(self) -> list[TileKey]:
        g = self._grid()
        ts = g.tile_size
        return [(tc, tr) for tr in range(-(-g.height // ts)) for tc in range(-(-g.width // ts))]

    def tiles_since(self, version: int) -> set[TileKey] | None:
        """Tiles changed after ``version``, or None if a snapshot is needed."""
        if version < self._epoch or version > self.version:
            return None
        return {t for t, v in self._tile_versions.items() if v > version}

    # -- content
    def info(self) -> MapInfo:
        g = self._grid()
        return MapInfo(
            self.version, g.width, g.height, g.resolution_m, g.origin_x_m, g.origin_y_m, g.tile_size
        )

    def _layer(self, g: GridLike, wait: bool) -> Int8Grid | None:
        return None if self._overlay is None else self._overlay.layer_cells(self._geom(g), wait)

    def occupancy(self, wait: bool = False) -> Int8Grid:
        """The whole map with the revisions applied (int8 [h, w], row 0 = lowest y).

        ``wait``: on a worker thread, wait for a revision layer being painted."""
        return self._composited(self._grid(), wait)

    def edited(self, wait: bool = False) -> npt.NDArray[np.bool_] | None:
        """Cells an active map revision sets by hand (bool [h, w], row 0 = lowest y), or None
        when there is no revision layer for the current grid (yet)."""
        g = self._grid()
        layer = self._layer(g, wait)
        if layer is None or layer.shape != (g.height, g.width):
            return None
        return np.asarray(layer != NO_EDIT)

    def _composited(self, g: GridLike, wait: bool) -> Int8Grid:
        occ = g.occupancy()
        layer = self._layer(g, wait)
        if layer is not None and layer.shape == occ.shape:
            occ = composite(occ, layer)
        return np.ascontiguousarray(occ, dtype=np.int8)

    def _encode_tile(self, g: GridLike, layer: Int8Grid | None, key: TileKey) -> bytes:
        tc, tr = key
        c0, r0, w, h = g.tile_bounds(tc, tr)
        cells = g.tile_occupancy(tc, tr)
        if layer is not None and layer.shape == (g.height, g.width):
            cells = composite(cells, layer[r0 : r0 + h, c0 : c0 + w])
        z = zlib.compress(np.ascontiguousarray(cells, dtype=np.int8).tobytes(), self._level)
        return _TILE.pack(tc, tr, c0, r0, w, h, len(z)) + z

    def _tile_payload(self, key: TileKey) -> bytes:
        cached = self._cache.get(key)
        if cached is not None:
            return cached
        g = self._grid()
        payload = self._encode_tile(g, self._layer(g, False), key)
        self._cache[key] = payload
        return payload

    def _in_bounds(self, tiles: Iterable[TileKey]) -> list[TileKey]:
        g = self._grid()
        ntx, nty = -(-g.width // g.tile_size), -(-g.height // g.tile_size)
        return sorted(t for t in set(tiles) if 0 <= t[0] < ntx and 0 <= t[1] < nty)

    async def prepare_tiles(self, tiles: Iterable[TileKey]) -> None:
        """Encode the uncached ones of ``tiles`` on a worker thread when there are at least
        :data:`OFFLOAD_TILES` of them (a re-composition's delta: hundreds of tiles, a stall of
        the loop if compressed on it); one batch at a time, shared by every client waiting.
        The grid is read while the loop goes on: a payload is kept only if its tile has not
        changed since the batch started (else the next frame encodes it afresh)."""
        if self._tile_job is not None:
            await asyncio.shield(self._tile_job)
        missing = [t for t in self._in_bounds(tiles) if t not in self._cache]
        if len(missing) < OFFLOAD_TILES:
            return
        g = self._grid()
        layer = self._layer(g, False)
        versions = [self._tile_versions.get(t, 0) for t in missing]
        geom = self._geom(g)

        def encode() -> list[bytes]:
            return [self._encode_tile(g, layer, t) for t in missing]

        job = asyncio.ensure_future(asyncio.to_thread(encode))
        self._tile_job = job
        try:
            payloads = await asyncio.shield(job)
        finally:
            self._tile_job = None
        if self._grid() is not g or self._geometry != geom:
            return
        for key, version, payload in zip(missing, versions, payloads, strict=True):
            if self._tile_versions.get(key, 0) == version and key not in self._cache:
                self._cache[key] = payload
        self.tile_batches_encoded += 1

    def tiles_frame(self, tiles: Iterable[TileKey]) -> bytes:
        """A MapTiles frame (``server.stream.protocol_binary``) with the current content of ``tiles``."""
        g = self._grid()
        keys = self._in_bounds(tiles)
        shared = (self.version, self._epoch, tuple(keys))
        if self._last_frame is not None and self._last_frame[0] == shared:
            return self._last_frame[1]  # the same delta for every viewer that is up to date
        head = _HEAD.pack(
            pb.FrameKind.MAP_TILES,
            pb.FORMAT,
            0,
            self.version,
            g.origin_x_m,
            g.origin_y_m,
            g.resolution_m,
            g.width,
            g.height,
            len(keys),
        )
        frame = head + b"".join(self._tile_payload(k) for k in keys)
        self._last_frame = (shared, frame)
        return frame

    def _encode_snapshot(
        self, g: GridLike, version: int, info: MapInfo, wait: bool
    ) -> tuple[int, MapInfo, bytes]:
        occ = self._composited(g, wait).tobytes()
        snap = pb.MapSnapshot(version, g.origin_x_m, g.origin_y_m, g.resolution_m, g.width, g.height, occ)
        frame = pb.encode(snap, self._level)
        self.snapshots_encoded += 1
        return version, info, frame

    def snapshot_frame(self) -> bytes:
        """A MapSnapshot frame of the current map, built now (cached per version)."""
        if self._snapshot is None or self._snapshot[0] != self.version:
            self._snapshot = self._encode_snapshot(self._grid(), self.version, self.info(), False)
        return self._snapshot[2]

    def ready_snapshot(self) -> tuple[int, MapInfo, bytes] | None:
        """The last snapshot encoded, if the geometry has not changed since (its version may
        be older than the map: the client then needs ``tiles_since(version)`` after it)."""
        snap = self._snapshot
        return snap if snap is not None and snap[0] >= self._epoch else None

    async def prepare_snapshot(self) -> None:
        """Encode a snapshot of the current version on a worker thread (one at a time; every
        client waiting shares it). The grid is read while the loop goes on mapping: a cell a
        newer scan changed meanwhile is in a tile changed after the snapshot's version, which
        the client gets next, so the torn read never shows."""
        if self._snapshot is not None and self._snapshot[0] == self.version:
            return
        if self._encoding is None:
            version, info = self.version, self.info()
            job = asyncio.to_thread(self._encode_snapshot, self._grid(), version, info, True)
            fut = asyncio.ensure_future(job)
            self._encoding = fut
            try:
                snap = await asyncio.shield(fut)
            finally:
                self._encoding = None
            if self._snapshot is None or snap[0] > self._snapshot[0]:
                self._snapshot = snap
            return
        await asyncio.shield(self._encoding)
