"""Binary websocket frames: the map snapshot, map tile deltas and the laser scan.

Every binary frame starts with a 4-byte common header, little-endian:
``kind u8`` (1 MapSnapshot, 2 MapTiles, 3 Scan, 4 VideoFrame), ``format u8`` (1), ``reserved u16`` (0).
Then, per kind (all little-endian, no padding):

* MapSnapshot (44-byte header): ``map_version i64, origin_x_m f64, origin_y_m f64,
  resolution_m f64, width u32, height u32``, then the zlib-compressed int8 cells, row-major,
  row 0 = lowest y (ROS ``OccupancyGrid`` order), -1 unknown, 0..100 occupancy percent.
* MapTiles (48-byte header): ``map_version i64, origin_x_m f64, origin_y_m f64,
  resolution_m f64, width u32, height u32, count u32``, then ``count`` tiles, each a 20-byte
  header ``tile_col u16, tile_row u16, col0 u32, row0 u32, w u16, h u16, nbytes u32`` and
  ``nbytes`` of zlib-compressed int8 cells (``h`` rows of ``w``; cell (col0, row0) first).
  The grid geometry is repeated so a client can tell that its snapshot no longer matches.
* Scan (40-byte header): ``stamp_ns i64, pose_x_m f64, pose_y_m f64, pose_theta_rad f64,
  count u32``, then ``count`` points as float32 ``x_m, y_m`` pairs in the robot frame. The pose
  is T_world_robot at the scan's time. 40 is a multiple of 4, so a ``Float32Array`` can view
  the points in place.
* VideoFrame (20-byte header): ``stamp_ns i64`` (when the frame was captured, the server's
  monotonic clock), ``width u16, height u16, camera u8, reserved u8, seq u16`` (the lane's
  frame number, acknowledged by ``VideoAck``), then one JPEG image. Sent only on the JPEG
  fallback lane (``docs/video.md``).

Decoders enforce size limits and raise ``BinaryFrameError``; encoders are pure.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass
from enum import IntEnum

import numpy as np
import numpy.typing as npt

from server.errors import BinaryFrameError

FORMAT = 1
#: Decoder limits: cells per snapshot and tile edge (a 100 m x 100 m map at 2 cm is 25 M cells).
MAX_MAP_CELLS = 64 * 1024 * 1024
MAX_TILE_EDGE = 1024
MAX_SCAN_POINTS = 100_000
MAX_JPEG_BYTES = 4 * 1024 * 1024

_COMMON = struct.Struct("<BBH")
_SNAPSHOT = struct.Struct("<qdddII")
_TILES = struct.Struct("<qdddIII")
_TILE = struct.Struct("<HHIIHHI")
_SCAN = struct.Struct("<qdddI")
_VIDEO = struct.Struct("<qHHBBH")


class FrameKind(IntEnum):
    """The first byte of a binary frame."""

    MAP_SNAPSHOT = 1
    MAP_TILES = 2
    SCAN = 3
    VIDEO_FRAME = 4


@dataclass(frozen=True, slots=True)
class MapSnapshot:
    """The whole map. ``cells``: raw int8 bytes, ``height`` rows of ``width``, row 0 = lowest y."""

    map_version: int
    origin_x_m: float
    origin_y_m: float
    resolution_m: float
    width: int
    height: int
    cells: bytes


@dataclass(frozen=True, slots=True)
class Tile:
    """One changed tile: ``h`` rows of ``w`` raw int8 cells starting at cell (col0, row0)."""

    tile_col: int
    tile_row: int
    col0: int
    row0: int
    w: int
    h: int
    cells: bytes


@dataclass(frozen=True, slots=True)
class MapTiles:
    """Tiles changed up to ``map_version``, for a grid of the given geometry."""

    map_version: int
    origin_x_m: float
    origin_y_m: float
    resolution_m: float
    width: int
    height: int
    tiles: tuple[Tile, ...]


@dataclass(frozen=True, slots=True)
class Scan:
    """Laser end points in the robot frame and the pose T_world_robot they belong to."""

    stamp_ns: int
    pose_x_m: float
    pose_y_m: float
    pose_theta_rad: float
    points_xy: bytes  # float32 x, y pairs, little-endian

    @property
    def count(self) -> int:
        """Number of points."""
        return len(self.points_xy) // 8


@dataclass(frozen=True, slots=True)
class VideoFrame:
    """One camera frame on the JPEG lane: capture time, size, camera 1..3, the JPEG bytes."""

    stamp_ns: int
    width: int
    height: int
    camera: int
    jpeg: bytes
    #: The lane's frame number (mod 2^16) the console acknowledges with ``VideoAck``.
    seq: int = 0


BinaryMessage = MapSnapshot | MapTiles | Scan | VideoFrame


def scan_from_points(stamp_ns: int, pose: tuple[float, float, float], xy_m: npt.NDArray[np.floating]) -> Scan:
    """Build a Scan from an ``[n, 2]`` array of robot-frame points."""
    pts = np.ascontiguousarray(xy_m, dtype="<f4").reshape(-1, 2)
    return Scan(stamp_ns, pose[0], pose[1], pose[2], pts.tobytes())


def encode(msg: BinaryMessage, level: int = 6) -> bytes:
    """Serialise a binary message (zlib ``level`` for map cells)."""
    if isinstance(msg, MapSnapshot):
        if len(msg.cells) != msg.width * msg.height:
            raise ValueError("snapshot cells do not match width*height")
        head = _COMMON.pack(FrameKind.MAP_SNAPSHOT, FORMAT, 0) + _SNAPSHOT.pack(
            msg.map_version, msg.origin_x_m, msg.origin_y_m, msg.resolution_m, msg.width, msg.height
        )
        return head + zlib.compress(msg.cells, level)
    if isinstance(msg, MapTiles):
        parts = [
            _COMMON.pack(FrameKind.MAP_TILES, FORMAT, 0),
            _TILES.pack(
                msg.map_version,
                msg.origin_x_m,
                msg.origin_y_m,
                msg.resolution_m,
                msg.width,
                msg.height,
                len(msg.tiles),
            ),
        ]
        for t in msg.tiles:
            if len(t.cells) != t.w * t.h:
                raise ValueError("tile cells do not match w*h")
            z = zlib.compress(t.cells, level)
            parts.append(_TILE.pack(t.tile_col, t.tile_row, t.col0, t.row0, t.w, t.h, len(z)))
            parts.append(z)
        return b"".join(parts)
    if isinstance(msg, VideoFrame):
        if len(msg.jpeg) > MAX_JPEG_BYTES:
            raise ValueError("JPEG frame exceeds the size limit")
        if not 0 <= msg.seq < 1 << 16:
            raise ValueError("VideoFrame seq must be 0..65535")
        head = _COMMON.pack(FrameKind.VIDEO_FRAME, FORMAT, 0)
        return head + _VIDEO.pack(msg.stamp_ns, msg.width, msg.height, msg.camera, 0, msg.seq) + msg.jpeg
    if len(msg.points_xy) % 8:
        raise ValueError("scan points must be float32 pairs")
    head = _COMMON.pack(FrameKind.SCAN, FORMAT, 0) + _SCAN.pack(
        msg.stamp_ns, msg.pose_x_m, msg.pose_y_m, msg.pose_theta_rad, msg.count
    )
    return head + msg.points_xy


def _inflate(data: bytes, expected: int) -> bytes:
    d = zlib.decompressobj()
    try:
        out = d.decompress(data, expected + 1)
    except zlib.error as exc:
        raise BinaryFrameError(f"bad zlib data: {exc}") from exc
    if len(out) != expected or not d.eof:
        raise BinaryFrameError(f"cells inflate to {len(out)} bytes, expected {expected}")
    return out


def decode(frame: bytes) -> BinaryMessage:
    """Parse a binary frame (used by tests, the benchmark client; the console does the same).

    Raises:
        BinaryFrameError: truncated, unknown kind or format, or sizes beyond the limits.
    """
    if len(frame) < _COMMON.size:
        raise BinaryFrameError("frame shorter than the common header")
    kind, fmt, _ = _COMMON.unpack_from(frame, 0)
    if fmt != FORMAT:
        raise BinaryFrameError(f"unknown binary format {fmt}")
    off = _COMMON.size
    if kind == FrameKind.MAP_SNAPSHOT:
        if len(frame) < off + _SNAPSHOT.size:
            raise BinaryFrameError("truncated snapshot header")
        ver, ox, oy, res, w, h = _SNAPSHOT.unpack_from(frame, off)
        if w * h > MAX_MAP_CELLS:
            raise BinaryFrameError(f"snapshot of {w}x{h} cells exceeds the limit")
        cells = _inflate(frame[off + _SNAPSHOT.size :], w * h)
        return MapSnapshot(ver, ox, oy, res, w, h, cells)
    if kind == FrameKind.MAP_TILES:
        if len(frame) < off + _TILES.size:
            raise BinaryFrameError("truncated tiles header")
        ver, ox, oy, res, w, h, count = _TILES.unpack_from(frame, off)
        off += _TILES.size
        tiles = []
        for _ in range(count):
            if len(frame) < off + _TILE.size:
                raise BinaryFrameError("truncated tile header")
            tc, tr, c0, r0, tw, th, n = _TILE.unpack_from(frame, off)
            off += _TILE.size
            if tw > MAX_TILE_EDGE or th > MAX_TILE_EDGE:
                raise BinaryFrameError(f"tile of {tw}x{th} exceeds the limit")
            if len(frame) < off + n:
                raise BinaryFrameError("truncated tile data")
            tiles.append(Tile(tc, tr, c0, r0, tw, th, _inflate(frame[off : off + n], tw * th)))
            off += n
        if off != len(frame):
            raise BinaryFrameError("trailing bytes after the last tile")
        return MapTiles(ver, ox, oy, res, w, h, tuple(tiles))
    if kind == FrameKind.SCAN:
        if len(frame) < off + _SCAN.size:
            raise BinaryFrameError("truncated scan header")
        stamp, x, y, th, count = _SCAN.unpack_from(frame, off)
        off += _SCAN.size
        if count > MAX_SCAN_POINTS:
            raise BinaryFrameError(f"scan of {count} points exceeds the limit")
        if len(frame) != off + 8 * count:
            raise BinaryFrameError("scan length does not match its point count")
        return Scan(stamp, x, y, th, frame[off:])
    if kind == FrameKind.VIDEO_FRAME:
        if len(frame) < off + _VIDEO.size:
            raise BinaryFrameError("truncated video frame header")
        stamp, w, h, camera, _, seq = _VIDEO.unpack_from(frame, off)
        jpeg = frame[off + _VIDEO.size :]
        if len(jpeg) > MAX_JPEG_BYTES:
            raise BinaryFrameError("JPEG frame exceeds the size limit")
        return VideoFrame(stamp, w, h, camera, jpeg, seq)
    raise BinaryFrameError(f"unknown binary frame kind {kind}")


def cells_array(cells: bytes, w: int, h: int) -> npt.NDArray[np.int8]:
    """View raw cells as an ``int8 [h, w]`` array."""
    return np.frombuffer(cells, dtype=np.int8).reshape(h, w)
