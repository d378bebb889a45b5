"""Offline GPS tile archives (``server.http.tile_sources``): tiny MBTiles and PMTiles files made
in the test, read back through the real sqlite3 and pmtiles code."""

from __future__ import annotations

import sqlite3
import struct
import zlib
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pmtiles.tile import Compression, TileType, zxy_to_tileid
from pmtiles.writer import Writer

from server.http.tile_sources import MBTiles, PMTiles, TileSourceError, in_world, open_tiles


def png(rgb: tuple[int, int, int], size: int = 8) -> bytes:
    """A real ``size`` x ``size`` PNG of one colour (stdlib only)."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    row = b"\x00" + bytes(rgb) * size
    ihdr = struct.pack(">IIBBBBB", size, size, 8, 2, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", ihdr)
        + chunk(b"IDAT", zlib.compress(row * size))
        + chunk(b"IEND", b"")
    )


def make_mbtiles(
    path: Path, tiles: dict[tuple[int, int, int], bytes], meta: dict[str, str] | None = None
) -> Path:
    """An MBTiles file with ``tiles`` keyed by XYZ (stored TMS, as the spec says)."""
    db = sqlite3.connect(path)
    db.execute("CREATE TABLE metadata (name TEXT, value TEXT)")
    db.execute(
        "CREATE TABLE tiles (zoom_level INTEGER, tile_column INTEGER, tile_row INTEGER, tile_data BLOB)"
    )
    fields = {"name": "site", "format": "png", "minzoom": "0", "maxzoom": "3", "attribution": "site survey"}
    db.executemany("INSERT INTO metadata VALUES (?, ?)", {**fields, **(meta or {})}.items())
    for (z, x, y), data in tiles.items():
        db.execute("INSERT INTO tiles VALUES (?, ?, ?, ?)", (z, x, (1 << z) - 1 - y, data))
    db.commit()
    db.close()
    return path


def make_pmtiles(
    path: Path, tiles: dict[tuple[int, int, int], bytes], tile_type: TileType = TileType.PNG
) -> Path:
    with path.open("wb") as f:
        w = Writer(f)
        for (z, x, y), data in sorted(tiles.items(), key=lambda kv: zxy_to_tileid(*kv[0])):
            w.write_tile(zxy_to_tileid(z, x, y), data)
        w.finalize(
            {
                "tile_type": tile_type,
                "tile_compression": Compression.NONE,
                "min_zoom": min(z for z, _, _ in tiles),
                "max_zoom": max(z for z, _, _ in tiles),
                "min_lon_e7": -1800000000,
                "min_lat_e7": -850000000,
                "max_lon_e7": 1800000000,
                "max_lat_e7": 850000000,
                "center_zoom": 0,
                "center_lon_e7": 0,
                "center_lat_e7": 0,
            },
            {"attribution": "pm site"},
        )
    return path


TILES = {
    (0, 0, 0): png((10, 20, 30)),
    (2, 1, 0): png((200, 0, 0)),  # north row at zoom 2: TMS row 3
    (2, 1, 3): png((0, 200, 0)),  # south row at zoom 2: TMS row 0
    (3, 5, 2): png((0, 0, 200)),
}


def test_mbtiles_flips_tms_rows_and_reads_its_metadata(tmp_path: Path) -> None:
    src = open_tiles(make_mbtiles(tmp_path / "a.mbtiles", TILES))
    assert isinstance(src, MBTiles)
    assert (src.info.kind, src.info.media_type, src.info.min_zoom, src.info.max_zoom) == (
        "mbtiles",
        "image/png",
        0,
        3,
    )
    assert src.info.attribution == "site survey"
    for (z, x, y), data in TILES.items():
        assert src.tile(z, x, y) == data
    assert src.tile(2, 1, 1) is None and src.tile(2, 1, 2) is None  # missing
    assert src.tile(2, 4, 0) is None and src.tile(2, 0, -1) is None and src.tile(31, 0, 0) is None  # outside
    src.close()


def test_mbtiles_is_opened_read_only_and_never_written(tmp_path: Path) -> None:
    path = make_mbtiles(tmp_path / "a.mbtiles", TILES)
    before = path.read_bytes()
    src = open_tiles(path)
    for _ in range(3):
        assert src.tile(0, 0, 0) == TILES[(0, 0, 0)]
    with pytest.raises(sqlite3.OperationalError, match="readonly"):
        src._db.execute("DELETE FROM tiles")  # the connection itself refuses writes
    src.close()
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.mbtiles"]  # no journal, no WAL


def test_a_tile_over_the_size_limit_is_not_read(tmp_path: Path) -> None:
    big = b"\x89PNG" + bytes(5000)
    src = MBTiles(
        make_mbtiles(tmp_path / "a.mbtiles", {(1, 0, 0): big, (1, 1, 0): b"small"}), max_tile_bytes=4096
    )
    assert src.tile(1, 0, 0) is None and src.tile(1, 1, 0) == b"small"
    pm = PMTiles(
        make_pmtiles(tmp_path / "a.pmtiles", {(1, 0, 0): big, (1, 1, 0): b"small"}), max_tile_bytes=4096
    )
    assert pm.tile(1, 0, 0) is None and pm.tile(1, 1, 0) == b"small"


def test_pmtiles_reads_xyz_tiles(tmp_path: Path) -> None:
    src = open_tiles(make_pmtiles(tmp_path / "a.pmtiles", TILES))
    assert isinstance(src, PMTiles)
    assert (src.info.kind, src.info.min_zoom, src.info.max_zoom, src.info.attribution) == (
        "pmtiles",
        0,
        3,
        "pm site",
    )
    for (z, x, y), data in TILES.items():
        assert src.tile(z, x, y) == data
    assert src.tile(2, 1, 1) is None and src.tile(3, 8, 0) is None
    src.close()


@pytest.mark.parametrize(
    ("make", "reason"),
    [
        (lambda p: p.write_bytes(b"GIF89a not a tile archive"), "neither an MBTiles"),
        (lambda p: p.write_bytes(b""), "neither an MBTiles"),
        (lambda p: make_mbtiles(p, TILES, {"format": "pbf"}), "not a raster image"),
        (lambda p: make_mbtiles(p, TILES, {"minzoom": "5", "maxzoom": "2"}), "minzoom 5 > maxzoom 2"),
        (lambda p: make_mbtiles(p, TILES, {"maxzoom": "deep"}), "'deep' is not an integer"),
        (lambda p: make_pmtiles(p, TILES, TileType.MVT), "tile type MVT is not a raster image"),
    ],
)
def test_bad_archives_are_refused_with_the_reason(tmp_path: Path, make: object, reason: str) -> None:
    path = tmp_path / "bad.tiles"
    make(path)  # type: ignore[operator]
    with pytest.raises(TileSourceError, match=reason):
        open_tiles(path)


def test_a_sqlite_file_without_tiles_and_a_missing_file_are_refused(tmp_path: Path) -> None:
    db = sqlite3.connect(tmp_path / "other.db")
    db.execute("CREATE TABLE t (a)")
    db.commit()
    db.close()
    with pytest.raises(TileSourceError, match="not an MBTiles file"):
        open_tiles(tmp_path / "other.db")
    with pytest.raises(TileSourceError, match="No such file"):
        open_tiles(tmp_path / "absent.mbtiles")


@pytest.fixture(scope="module")
def both(tmp_path_factory: pytest.TempPathFactory) -> tuple[MBTiles, PMTiles]:
    d = tmp_path_factory.mktemp("tiles")
    mb, pm = (
        open_tiles(make_mbtiles(d / "a.mbtiles", TILES)),
        open_tiles(make_pmtiles(d / "a.pmtiles", TILES)),
    )
    assert isinstance(mb, MBTiles) and isinstance(pm, PMTiles)
    return mb, pm


@settings(max_examples=300, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.integers(-2, 33), st.integers(-5, 300), st.integers(-5, 300))
def test_any_coordinates_give_the_stored_tile_or_none(
    both: tuple[MBTiles, PMTiles], z: int, x: int, y: int
) -> None:
    want = TILES.get((z, x, y))
    for src in both:
        assert src.tile(z, x, y) == want
    assert in_world(z, x, y) == (0 <= z <= 30 and 0 <= x < 2**z and 0 <= y < 2**z)
