"""Map files: PGM/YAML golden bytes, nav2 load rules checked independently, PNG, npz, zip."""

from __future__ import annotations

import io
import math
import os
import stat
import zipfile
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from PIL import Image

from mapping import mapfiles
from mapping.grid import GridConfig, OccupancyGrid
from mapping.map_codec import MAX_ABS_ORIGIN_M
from mapping.mapfiles import MapFileError
from mapping.types import Beams, Pose2D

# Occupancy 2x3, row 0 = lowest y: unknown, free, occupied / 20 (free), 21 (unknown), 65 (occupied).
OCC = np.array([[-1, 0, 100], [20, 21, 65]], dtype=np.int8)
# Image rows run top (highest y) to bottom.
GOLDEN_PGM = b"P5\n# CREATOR: amr-console 0.250 m/pix\n3 2\n255\n" + bytes([254, 205, 0, 205, 254, 0])
GOLDEN_YAML = (
    b"image: map.pgm\nmode: trinary\nresolution: 0.25\norigin: [-1.5, 2.0, 0.0]\nnegate: 0\n"
    b"occupied_thresh: 0.65\nfree_thresh: 0.196\n"
)


def classes(occ: np.ndarray) -> np.ndarray:
    """0 free, 1 occupied, 2 unknown: the classes a trinary file can carry."""
    out = np.full(occ.shape, 2, dtype=np.int8)
    out[(occ >= 0) & (occ <= 20)] = 0
    out[occ >= 65] = 1
    return out


def grid_of(occ: np.ndarray, res: float = 0.25, ox: float = -1.5, oy: float = 2.0) -> OccupancyGrid:
    # Build with known log-odds so that occupancy() reproduces ``occ`` exactly (no clamping).
    g = OccupancyGrid.from_occupancy(occ, res, ox, oy, GridConfig(p_clamp_min=0.001, p_clamp_max=0.999))
    np.testing.assert_array_equal(g.occupancy(), np.clip(occ, -1, 100))
    return g


def nav2_load(yaml_path: Path) -> tuple[np.ndarray, float, tuple[float, float, float]]:
    """nav2 ``loadMapFromFile`` (trinary) written from console.md 1.4, with pillow decoding."""
    doc = yaml.safe_load(yaml_path.read_text())
    image = Path(doc["image"])
    if not image.is_absolute():
        image = yaml_path.parent / image
    img = Image.open(image)
    rgb = np.asarray(img.convert("RGB"), dtype=np.float64)
    channels = [rgb[..., 0], rgb[..., 1], rgb[..., 2]]
    if img.mode in ("LA", "RGBA"):
        channels.append(np.asarray(img.getchannel("A"), dtype=np.float64))
    shade = np.add.reduce(channels) / len(channels) / 255.0
    occ = shade if int(doc["negate"]) else 1.0 - shade
    h, w = shade.shape
    data = np.full(w * h, -1, dtype=np.int8)
    for y in range(h):
        for x in range(w):
            o = occ[y, x]
            value = 100 if o > doc["occupied_thresh"] else 0 if o < doc["free_thresh"] else -1
            data[w * (h - y - 1) + x] = value
    return data.reshape(h, w), float(doc["resolution"]), tuple(doc["origin"])


# --- golden bytes --------------------------------------------------------------------------


def test_pgm_and_yaml_golden_bytes_both_directions() -> None:
    pgm, yml = mapfiles.pgm_yaml_bytes(grid_of(OCC))
    assert pgm == GOLDEN_PGM
    assert yml == GOLDEN_YAML
    px, maxval = mapfiles.decode_pgm(GOLDEN_PGM)
    assert maxval == 255 and px.tolist() == [[254, 205, 0], [205, 254, 0]]
    meta = mapfiles.decode_yaml(GOLDEN_YAML)
    assert meta == mapfiles.MapYaml("map.pgm", 0.25, -1.5, 2.0, 0.0, False, 0.65, 0.196, "trinary")
    g = mapfiles.load_pgm_yaml_bytes(GOLDEN_PGM, GOLDEN_YAML)
    assert classes(g.occupancy()).tolist() == [[2, 0, 1], [0, 2, 1]]
    assert (g.origin_x_m, g.origin_y_m, g.resolution_m, g.width, g.height) == (-1.5, 2.0, 0.25, 3, 2)


def test_grey_205_is_unknown_with_0196_but_free_with_nav2s_025() -> None:
    free, unknown = 0, -1
    assert (
        mapfiles.occupancy_from_pixels(np.array([[205]]), None, mapfiles.decode_yaml(GOLDEN_YAML))[0, 0]
        == unknown
    )
    trap = mapfiles.decode_yaml(GOLDEN_YAML.replace(b"0.196", b"0.25"))
    assert mapfiles.occupancy_from_pixels(np.array([[205]]), None, trap)[0, 0] == free


@given(value=st.floats(-MAX_ABS_ORIGIN_M, MAX_ABS_ORIGIN_M))
def test_yaml_floats_round_trip_exactly_through_pyyaml(value: float) -> None:
    meta = mapfiles.decode_yaml(GOLDEN_YAML)
    text = mapfiles.encode_yaml(mapfiles.MapYaml("m.pgm", 0.05, value, -value, 0.0, False, 0.65, 0.196))
    back = mapfiles.decode_yaml(text)
    assert (back.origin_x_m, back.origin_y_m) == (value, -value) and meta.resolution_m == 0.25


def test_pgm_header_variants_decode() -> None:
    data = b"P5 # comment\n2 # w\n1\n65535\n" + bytes([0xFF, 0xFF, 0x00, 0x00])
    px, maxval = mapfiles.decode_pgm(data)
    assert maxval == 65535 and px.tolist() == [[255, 0]]


# --- round trips -----------------------------------------------------------------------------


occ_arrays = hnp.arrays(
    np.int8,
    hnp.array_shapes(min_dims=2, max_dims=2, min_side=1, max_side=24),
    elements=st.one_of(st.just(-1), st.integers(0, 100)),
)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    occ=occ_arrays,
    res=st.sampled_from([0.05, 0.1, 0.2, 0.25, 0.3]),
    ox=st.floats(-500, 500),
    oy=st.floats(-500, 500),
)
def test_save_load_keeps_free_occupied_unknown_exactly(
    tmp_path: Path, occ: np.ndarray, res: float, ox: float, oy: float
) -> None:
    g = grid_of(occ, res, ox, oy)
    mapfiles.save_pgm_yaml(g, tmp_path / "m.pgm", tmp_path / "m.yaml")
    back = mapfiles.load_map(tmp_path / "m.yaml")
    assert (back.width, back.height) == (g.width, g.height)
    assert (back.resolution_m, back.origin_x_m, back.origin_y_m) == (res, ox, oy)
    np.testing.assert_array_equal(classes(back.occupancy()), classes(occ))
    # ... and under nav2's own rules, implemented independently above.
    data, r, origin = nav2_load(tmp_path / "m.yaml")
    assert r == res and origin == (ox, oy, 0.0)
    expected = np.where(classes(occ) == 0, 0, np.where(classes(occ) == 1, 100, -1))
    np.testing.assert_array_equal(data, expected)
    # PNG with the same pixels, reached through a YAML that names it.
    mapfiles.save_png(g, tmp_path / "m.png")
    (tmp_path / "p.yaml").write_bytes(
        mapfiles.encode_yaml(mapfiles.decode_yaml(mapfiles.pgm_yaml_bytes(g, "m.png")[1]))
    )
    np.testing.assert_array_equal(classes(mapfiles.load_map(tmp_path / "p.yaml").occupancy()), classes(occ))
    np.testing.assert_array_equal(nav2_load(tmp_path / "p.yaml")[0], expected)


def test_npz_keeps_raw_log_odds_and_metadata(tmp_path: Path) -> None:
    g = OccupancyGrid(GridConfig(width_cells=50, height_cells=40, resolution_m=0.1, p_hit=0.8))
    g.integrate(
        Pose2D(0.0, 0.0, 0.3), Beams(0, np.linspace(-1, 1, 30), np.full(30, 1.7), np.ones(30, dtype=np.bool_))
    )
    mapfiles.save_npz(g, tmp_path / "g.npz")
    back = mapfiles.load_map(tmp_path / "g.npz")
    np.testing.assert_array_equal(back.logodds, g.logodds)
    np.testing.assert_array_equal(back.known_mask(), g.known_mask())
    assert (back.version, back.config.p_hit, back.origin_x_m, back.resolution_m) == (1, 0.8, -2.5, 0.1)
    # Mapping continues on the loaded grid exactly as on the original.
    b = Beams(0, np.array([0.5]), np.array([1.2]), np.array([True]))
    g.integrate(Pose2D(0.1, 0.0, 0.0), b)
    back.integrate(Pose2D(0.1, 0.0, 0.0), b)
    np.testing.assert_array_equal(back.logodds, g.logodds)


def test_zip_holds_pgm_and_yaml_and_loads_back() -> None:
    g = grid_of(OCC)
    data = mapfiles.map_zip_bytes(g, "office")
    with zipfile.ZipFile(io.BytesIO(data)) as zf:
        assert sorted(zf.namelist()) == ["office.pgm", "office.yaml"]
        assert zf.read("office.pgm") == GOLDEN_PGM
        assert b"image: office.pgm\n" in zf.read("office.yaml")
    back = mapfiles.load_zip_bytes(data)
    np.testing.assert_array_equal(classes(back.occupancy()), classes(OCC))
    with pytest.raises(ValueError, match="plain file name"):
        mapfiles.map_zip_bytes(g, "../evil")
    with pytest.raises(MapFileError, match="not a zip"):
        mapfiles.load_zip_bytes(b"PK garbage")


def test_loaded_map_keeps_mapping(tmp_path: Path) -> None:
    occ = np.zeros((20, 20), dtype=np.int8)
    mapfiles.save_pgm_yaml(grid_of(occ, 0.1, 0.0, 0.0), tmp_path / "m.pgm")
    g = mapfiles.load_map(tmp_path / "m.pgm")  # finds m.yaml beside it
    before = g.occupancy()[10, 15]
    g.integrate(Pose2D(0.55, 1.05, 0.0), Beams(0, np.array([0.0]), np.array([1.0]), np.array([True])))
    assert before == 3 and g.occupancy()[10, 15] > before and g.version == 1


# --- nav2 modes, alpha, negate ---------------------------------------------------------------


def meta(**kw: object) -> mapfiles.MapYaml:
    base = dict(image="x.png", resolution_m=1.0, origin_x_m=0.0, origin_y_m=0.0, origin_yaw_rad=0.0)
    base.update(negate=False, occupied_thresh=0.65, free_thresh=0.196, mode="trinary")
    base.update(kw)
    return mapfiles.MapYaml(**base)  # type: ignore[arg-type]


def test_load_modes_negate_and_alpha() -> None:
    px = np.array([[0, 205, 254, 128]], dtype=np.float64)
    assert mapfiles.occupancy_from_pixels(px, None, meta()).tolist() == [[100, -1, 0, -1]]
    assert mapfiles.occupancy_from_pixels(px, None, meta(negate=True)).tolist() == [[0, 100, 100, -1]]
    # scale: (occ - free) / (occ_t - free) * 100 between the thresholds; transparent -> unknown.
    scale = mapfiles.occupancy_from_pixels(px, np.array([[255, 255, 255, 0]]), meta(mode="scale"))
    assert scale.tolist() == [[100, 0, 0, -1]]
    mid = mapfiles.occupancy_from_pixels(np.array([[128]]), None, meta(mode="scale"))
    assert mid[0, 0] == round(((1 - 128 / 255) - 0.196) / (0.65 - 0.196) * 100)
    # raw: the grey value itself when 0..100.
    assert mapfiles.occupancy_from_pixels(np.array([[7, 100, 101]]), None, meta(mode="raw")).tolist() == [
        [7, 100, -1]
    ]
    # trinary averages opacity in as a fourth channel: transparent white is not free.
    white = np.array([[255, 255]])
    assert mapfiles.occupancy_from_pixels(white, np.array([[255, 0]]), meta()).tolist() == [[0, -1]]


def test_rgba_png_loads_through_pillow(tmp_path: Path) -> None:
    rgba = np.zeros((1, 2, 4), dtype=np.uint8)
    rgba[0, 0] = (0, 0, 0, 255)
    rgba[0, 1] = (254, 254, 254, 255)
    Image.fromarray(rgba, mode="RGBA").save(tmp_path / "c.png")
    (tmp_path / "c.yaml").write_text(
        "image: c.png\nresolution: 0.5\norigin: [1, 2, 0]\nnegate: 0\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    g = mapfiles.load_map(tmp_path / "c.yaml")
    assert g.occupancy().tolist() == [[97, 3]] and (g.origin_x_m, g.origin_y_m) == (1.0, 2.0)


# --- bad input -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (GOLDEN_PGM[:-1], "truncated pixel data"),
        (GOLDEN_PGM[:12], "truncated"),
        (b"\x89PNG garbage", "no P5 magic"),
        (b"P2\n1 1\n255\n0\n", "ASCII"),
        (b"P5\nabc 1\n255\n\x00", "not a number"),
        (b"P5\n0 1\n255\n", "empty image"),
        (b"P5\n100000 100000\n255\n", "exceed the limit"),
        (b"P5\n1 1\n0\n\x00", "maxval"),
        (b"P5\n1 1\n100\n\xff", "above maxval"),
    ],
)
def test_bad_pgm_gives_a_clear_error(data: bytes, message: str) -> None:
    with pytest.raises(MapFileError, match=message):
        mapfiles.decode_pgm(data)


@pytest.mark.parametrize(
    ("replace", "message"),
    [
        ((b"image: map.pgm\n", b""), "image: missing"),
        ((b"resolution: 0.25", b"resolution: -1"), "resolution: must be within"),
        ((b"resolution: 0.25", b"resolution: 1.0e-300"), "resolution: must be within 0.001..10 m"),
        ((b"resolution: 0.25", b"resolution: 11"), "resolution: must be within"),
        ((b"origin: [-1.5, 2.0, 0.0]", b"origin: [1.0e+9, 2, 0]"), r"origin: x and y must be within"),
        ((b"image: map.pgm", b"image: &a map.pgm"), "anchors are not allowed"),
        ((b"image: map.pgm", b"image: *a"), "aliases are not allowed"),
        ((b"origin: [-1.5, 2.0, 0.0]", b"origin: [1, 2]"), r"origin: expected \[x, y, yaw\]"),
        ((b"origin: [-1.5, 2.0, 0.0]", b"origin: [1, two, 0]"), "origin: expected a finite number"),
        ((b"negate: 0", b"negate: 2"), "negate: expected 0 or 1"),
        ((b"mode: trinary", b"mode: fancy"), "mode: expected"),
        ((b"free_thresh: 0.196", b"free_thresh: 0.9"), "free_thresh"),
        ((b"image: map.pgm", b"image: [unclosed"), "not valid YAML"),
    ],
)
def test_bad_yaml_names_the_key(replace: tuple[bytes, bytes], message: str) -> None:
    with pytest.raises(MapFileError, match=message):
        mapfiles.decode_yaml(GOLDEN_YAML.replace(*replace))


def test_billion_laughs_is_refused_with_a_short_message() -> None:
    lines = ["a0: &a0 [" + ",".join(["lol"] * 9) + "]"]
    lines += [f"a{i}: &a{i} [" + ",".join([f"*a{i - 1}"] * 9) + "]" for i in range(1, 9)]
    bomb = ("\n".join(lines) + "\nimage: *a8\n").encode()
    with pytest.raises(MapFileError, match="not allowed") as info:
        mapfiles.decode_yaml(bomb)
    assert len(str(info.value)) < 400


def test_error_messages_cut_quoted_values() -> None:
    with pytest.raises(MapFileError, match="mode: expected") as info:
        mapfiles.decode_yaml(GOLDEN_YAML.replace(b"mode: trinary", b"mode: " + b"x" * 5000))
    assert len(str(info.value)) < 200 and "..." in str(info.value)


def test_bad_files_on_disk_give_clear_errors_and_leave_nothing(tmp_path: Path) -> None:
    with pytest.raises(MapFileError, match=r"not valid YAML|expected a mapping"):
        mapfiles.decode_yaml(b"just text")
    (tmp_path / "m.yaml").write_bytes(GOLDEN_YAML)
    with pytest.raises(MapFileError, match="cannot read"):
        mapfiles.load_map(tmp_path / "m.yaml")  # the image is missing
    (tmp_path / "map.pgm").write_bytes(GOLDEN_PGM[:-3])
    with pytest.raises(MapFileError, match="truncated pixel data"):
        mapfiles.load_map(tmp_path / "m.yaml")
    (tmp_path / "r.yaml").write_bytes(GOLDEN_YAML.replace(b", 0.0]", b", 0.5]"))
    (tmp_path / "map.pgm").write_bytes(GOLDEN_PGM)
    with pytest.raises(MapFileError, match="yaw"):
        mapfiles.load_map(tmp_path / "r.yaml")
    (tmp_path / "bad.npz").write_bytes(b"not an npz")
    with pytest.raises(MapFileError, match="npz"):
        mapfiles.load_map(tmp_path / "bad.npz")
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(MapFileError, match="missing arrays"):
        mapfiles.load_map(tmp_path / "other.npz")
    with pytest.raises(MapFileError, match="needs its YAML"):
        mapfiles.load_map(tmp_path / "lonely.png")


def test_atomic_write_keeps_the_old_file_when_writing_fails(tmp_path: Path) -> None:
    target = tmp_path / "map.pgm"
    target.write_bytes(b"old")

    def boom(f: object) -> None:
        f.write(b"half")  # type: ignore[attr-defined]
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        mapfiles.atomic_write(target, boom)
    assert target.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["map.pgm"]
    # A successful write replaces the file with normal (umask) permissions, not 0600.
    old_umask = os.umask(0o022)
    try:
        mapfiles.atomic_write_bytes(tmp_path / "new.pgm", b"new")
    finally:
        os.umask(old_umask)
    assert (tmp_path / "new.pgm").read_bytes() == b"new"
    assert stat.S_IMODE((tmp_path / "new.pgm").stat().st_mode) == 0o644


@settings(max_examples=300, deadline=None)
@given(
    data=st.one_of(
        st.binary(max_size=200),
        st.binary(max_size=60).map(lambda b: b"P5\n" + b),
        st.tuples(st.integers(0, len(GOLDEN_PGM)), st.binary(max_size=8)).map(
            lambda t: GOLDEN_PGM[: t[0]] + t[1] + GOLDEN_PGM[t[0] + len(t[1]) :]
        ),
    )
)
def test_pgm_decoder_fuzz_only_raises_map_file_errors(data: bytes) -> None:
    try:
        px, maxval = mapfiles.decode_pgm(data, max_pixels=10_000)
    except MapFileError:
        return
    assert px.ndim == 2 and px.dtype == np.uint8 and 1 <= maxval <= 65535


@settings(max_examples=300, deadline=None)
@given(
    data=st.one_of(
        st.binary(max_size=200),
        st.tuples(st.integers(0, len(GOLDEN_YAML)), st.binary(min_size=1, max_size=6)).map(
            lambda t: GOLDEN_YAML[: t[0]] + t[1] + GOLDEN_YAML[t[0] + len(t[1]) :]
        ),
    )
)
def test_yaml_decoder_fuzz_only_raises_map_file_errors(data: bytes) -> None:
    try:
        meta = mapfiles.decode_yaml(data)
    except MapFileError:
        return
    assert (
        meta.resolution_m > 0 and math.isfinite(meta.origin_x_m) and meta.mode in ("trinary", "scale", "raw")
    )


ZIP = mapfiles.map_zip_bytes(grid_of(np.tile(OCC, (8, 8))), "m")


@settings(max_examples=300, deadline=None)
@given(pos=st.integers(0, len(ZIP) - 1), junk=st.binary(min_size=1, max_size=16), cut=st.booleans())
def test_zip_loader_fuzz_only_raises_map_file_errors(pos: int, junk: bytes, cut: bool) -> None:
    data = ZIP[:pos] if cut else ZIP[:pos] + junk + ZIP[pos + len(junk) :]
    try:
        grid = mapfiles.load_zip_bytes(data)
    except MapFileError:
        return
    assert grid.width >= 1 and grid.height >= 1


PNG = mapfiles.png_bytes(grid_of(np.tile(OCC, (8, 8))))


@settings(max_examples=300, deadline=None)
@given(pos=st.integers(0, len(PNG) - 1), junk=st.binary(min_size=1, max_size=8), cut=st.booleans())
def test_image_loader_fuzz_only_raises_map_file_errors(pos: int, junk: bytes, cut: bool) -> None:
    data = PNG[:pos] if cut else PNG[:pos] + junk + PNG[pos + len(junk) :]
    try:
        grid = mapfiles.grid_from_image(data, mapfiles.decode_yaml(GOLDEN_YAML))
    except MapFileError:
        return
    assert grid.width >= 1 and grid.height >= 1


def test_npz_loader_survives_corruption(tmp_path: Path) -> None:
    mapfiles.save_npz(grid_of(np.tile(OCC, (8, 8))), tmp_path / "g.npz")
    good = (tmp_path / "g.npz").read_bytes()
    rng = np.random.default_rng(3)
    for _ in range(300):
        pos = int(rng.integers(len(good)))
        junk = rng.bytes(int(rng.integers(1, 9)))
        data = good[:pos] if rng.random() < 0.3 else good[:pos] + junk + good[pos + len(junk) :]
        (tmp_path / "f.npz").write_bytes(data)
        try:
            grid = mapfiles.load_npz(tmp_path / "f.npz")
        except MapFileError:
            continue
        assert grid.logodds.shape == (2 * 8, 3 * 8)


def test_npz_size_limit_is_checked_before_inflating(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    mapfiles.save_npz(grid_of(np.zeros((100, 100), dtype=np.int8)), tmp_path / "g.npz")
    monkeypatch.setattr(mapfiles, "MAX_PIXELS", 1000)
    with pytest.raises(MapFileError, match="exceeds the limit"):
        mapfiles.load_npz(tmp_path / "g.npz")
