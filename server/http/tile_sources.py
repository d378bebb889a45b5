"""Offline raster tiles for the GPS world map: an MBTiles or PMTiles file on the robot.

The robot has no internet, so a site can copy a tile archive of its area onto it and set
``[server] gps_tiles_file``; the console's GPS panel then loads ``/api/gps/tiles/{z}/{x}/{y}``
(``server.http.gps``). Both formats are read-only here and checked when opened:

* **MBTiles** (an SQLite database, https://github.com/mapbox/mbtiles-spec): opened with the
  standard library's ``sqlite3`` in ``mode=ro`` (never written, no journal); ``metadata``
  gives the format, zoom range and attribution; rows are TMS, so XYZ ``y`` is flipped
  (``2**z - 1 - y``).
* **PMTiles v3** (one file with a directory of tiles, https://github.com/protomaps/PMTiles):
  the header and directories are decoded by the ``pmtiles`` package; rows are XYZ.

Leaflet draws raster tiles only, so vector archives (MVT, ``pbf``) are refused with a reason.
A tile larger than ``max_tile_bytes`` is not read at all (the length is known first).
"""

from __future__ import annotations

import contextlib
import mmap
import sqlite3
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, Protocol

from server.errors import TileSourceError

MAX_TILE_BYTES = 1024 * 1024
MAX_ZOOM = 30
_MAX_DIRECTORY_BYTES = 4 * 1024 * 1024

_MEDIA = {"png": "image/png", "jpg": "image/jpeg", "jpeg": "image/jpeg", "webp": "image/webp"}
_SQLITE_MAGIC = b"SQLite format 3\x00"
_PMTILES_MAGIC = b"PMTiles"


@dataclass(frozen=True)
class TileInfo:
    """What the console needs to know of an archive."""

    kind: str  # "mbtiles" | "pmtiles"
    media_type: str
    min_zoom: int
    max_zoom: int
    attribution: str


class TileSource(Protocol):
    info: TileInfo

    def tile(self, z: int, x: int, y: int) -> bytes | None:
        """The tile at XYZ ``z/x/y``, or None when the archive has none (or it is too large)."""
        ...

    def close(self) -> None: ...


def in_world(z: int, x: int, y: int) -> bool:
    """True when ``z/x/y`` names a tile of the Web Mercator pyramid."""
    return 0 <= z <= MAX_ZOOM and 0 <= x < (1 << z) and 0 <= y < (1 << z)


def _zoom(text: str | None, default: int, what: str) -> int:
    if text is None or text == "":
        return default
    try:
        value = int(text)
    except ValueError:
        raise TileSourceError(f"metadata {what} {text[:40]!r} is not an integer") from None
    if not 0 <= value <= MAX_ZOOM:
        raise TileSourceError(f"metadata {what} {value} is outside 0..{MAX_ZOOM}")
    return value


class MBTiles:
    """A read-only MBTiles file (one connection behind a lock; reads are short)."""

    def __init__(self, path: Path, max_tile_bytes: int = MAX_TILE_BYTES) -> None:
        self._max = max_tile_bytes
        self._lock = threading.Lock()
        try:
            self._db = sqlite3.connect(
                f"{path.resolve().as_uri()}?mode=ro", uri=True, check_same_thread=False
            )
        except sqlite3.Error as exc:
            raise TileSourceError(f"{path}: cannot open as SQLite ({exc})") from None
        try:
            rows = self._db.execute("SELECT name, value FROM metadata").fetchall()
            self._db.execute("SELECT zoom_level, tile_column, tile_row, tile_data FROM tiles LIMIT 0")
        except sqlite3.Error as exc:
            self._db.close()
            raise TileSourceError(f"{path}: not an MBTiles file ({exc})") from None
        meta = {str(k): str(v) for k, v in rows if k is not None and v is not None}
        fmt = meta.get("format", "png").lower()
        if fmt not in _MEDIA:
            self._db.close()
            raise TileSourceError(
                f"{path}: tile format {fmt[:20]!r} is not a raster image (png, jpg, webp); "
                "the GPS map draws raster tiles only"
            )
        lo = _zoom(meta.get("minzoom"), 0, "minzoom")
        hi = _zoom(meta.get("maxzoom"), MAX_ZOOM, "maxzoom")
        if lo > hi:
            self._db.close()
            raise TileSourceError(f"{path}: minzoom {lo} > maxzoom {hi}")
        self.info = TileInfo("mbtiles", _MEDIA[fmt], lo, hi, meta.get("attribution", "")[:500])

    def tile(self, z: int, x: int, y: int) -> bytes | None:
        if not in_world(z, x, y):
            return None
        row = (1 << z) - 1 - y  # MBTiles rows are TMS: row 0 is the south edge
        with self._lock:
            found = self._db.execute(
                "SELECT length(tile_data), CASE WHEN length(tile_data) <= ? THEN tile_data END"
                " FROM tiles WHERE zoom_level = ? AND tile_column = ? AND tile_row = ?",
                (self._max, z, x, row),
            ).fetchone()
        if found is None or found[1] is None:
            return None
        data = found[1]
        return bytes(data) if isinstance(data, (bytes, memoryview)) else None

    def close(self) -> None:
        with self._lock:
            self._db.close()


class PMTiles:
    """A read-only PMTiles v3 file (memory-mapped; directories decoded by ``pmtiles``)."""

    def __init__(self, path: Path, max_tile_bytes: int = MAX_TILE_BYTES) -> None:
        from pmtiles.tile import Compression, TileType, deserialize_header

        self._max = max_tile_bytes
        self._file: BinaryIO = path.open("rb")
        try:
            self._map = mmap.mmap(self._file.fileno(), 0, access=mmap.ACCESS_READ)
        except (OSError, ValueError) as exc:
            self._file.close()
            raise TileSourceError(f"{path}: cannot map the file ({exc})") from None
        try:
            header = deserialize_header(self._map[0:127])
        except Exception as exc:  # the package raises its own types, and ValueError for enums
            self.close()
            raise TileSourceError(f"{path}: not a PMTiles v3 file ({type(exc).__name__})") from None
        media = {TileType.PNG: "image/png", TileType.JPEG: "image/jpeg", TileType.WEBP: "image/webp"}
        if header["tile_type"] not in media:
            self.close()
            raise TileSourceError(
                f"{path}: tile type {header['tile_type'].name} is not a raster image (png, jpg, webp); "
                "the GPS map draws raster tiles only"
            )
        if header["tile_compression"] not in (Compression.NONE, Compression.UNKNOWN):
            self.close()
            raise TileSourceError(f"{path}: compressed raster tiles ({header['tile_compression'].name})")
        if header["internal_compression"] != Compression.GZIP:
            self.close()
            raise TileSourceError(f"{path}: directories must be gzip-compressed")
        lo, hi = int(header["min_zoom"]), int(header["max_zoom"])
        if not 0 <= lo <= hi <= MAX_ZOOM:
            self.close()
            raise TileSourceError(f"{path}: zoom range {lo}..{hi} is not within 0..{MAX_ZOOM}")
        self._header = header
        attribution = ""
        with contextlib.suppress(Exception):  # metadata is optional; a bad one is ignored
            attribution = str(self._metadata().get("attribution", ""))[:500]
        self.info = TileInfo("pmtiles", media[header["tile_type"]], lo, hi, attribution)

    def _bytes(self, offset: int, length: int, limit: int) -> bytes | None:
        if length > limit or offset < 0 or offset + length > len(self._map):
            return None
        return bytes(self._map[offset : offset + length])

    def _metadata(self) -> dict[str, object]:
        import gzip
        import json

        h = self._header
        raw = self._bytes(h["metadata_offset"], h["metadata_length"], _MAX_DIRECTORY_BYTES)
        doc = json.loads(gzip.decompress(raw)) if raw else {}
        return doc if isinstance(doc, dict) else {}

    def tile(self, z: int, x: int, y: int) -> bytes | None:
        from pmtiles.tile import deserialize_directory, find_tile, zxy_to_tileid

        if not in_world(z, x, y) or not self.info.min_zoom <= z <= self.info.max_zoom:
            return None
        h = self._header
        tile_id = zxy_to_tileid(z, x, y)
        offset, length = h["root_offset"], h["root_length"]
        for _ in range(4):  # the spec's deepest directory tree
            raw = self._bytes(offset, length, _MAX_DIRECTORY_BYTES)
            if raw is None:
                return None
            entry = find_tile(deserialize_directory(raw), tile_id)
            if entry is None:
                return None
            if entry.run_length == 0:  # a leaf directory
                offset, length = h["leaf_directory_offset"] + entry.offset, entry.length
                continue
            return self._bytes(h["tile_data_offset"] + entry.offset, entry.length, self._max)
        return None

    def close(self) -> None:
        with contextlib.suppress(AttributeError, ValueError, BufferError):
            self._map.close()
        self._file.close()


def open_tiles(path: str | Path, max_tile_bytes: int = MAX_TILE_BYTES) -> TileSource:
    """Open an MBTiles or PMTiles file, told apart by its first bytes."""
    p = Path(path)
    try:
        with p.open("rb") as f:
            head = f.read(16)
    except OSError as exc:
        raise TileSourceError(f"{p}: {exc.strerror or exc}") from None
    if head.startswith(_SQLITE_MAGIC):
        return MBTiles(p, max_tile_bytes)
    if head.startswith(_PMTILES_MAGIC):
        return PMTiles(p, max_tile_bytes)
    raise TileSourceError(f"{p}: neither an MBTiles (SQLite) nor a PMTiles file")
