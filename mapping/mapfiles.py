"""Map files: ROS map_server / nav2 PGM+YAML (save and load), PNG, and ``.npz`` (raw log-odds).

PGM+YAML follows nav2's ``map_io`` rules (see ``docs``/console.md section 1.4):

- Saving is trinary: unknown -> 205, ``occupancy <= rint(free_thresh * 100)`` -> 254 (free),
  ``occupancy >= rint(occupied_thresh * 100)`` -> 0 (occupied), anything between -> 205. The
  YAML says ``mode: trinary``, ``negate: 0``, ``occupied_thresh: 0.65``, ``free_thresh: 0.196``
  and ``origin: [x, y, yaw]`` = the lower-left corner of the lower-left pixel. The image's top
  row is the map's highest-y row (our row ``height - 1``).
- ``free_thresh`` must stay 0.196, not nav2's saving default 0.25: grey 205 reloads as
  ``occ = 1 - 205/255 = 0.19608``, which is unknown with 0.196 but *free* with 0.25 (the
  round-trip trap of slam_toolbox #587).
- Loading takes any YAML nav2 accepts (modes trinary, scale, raw; ``negate``; PGM P5 or any
  image pillow reads) and gives an ``OccupancyGrid`` to keep mapping on (free and occupied
  cells become as certain as the grid's clamp bounds allow, unknown stays unknown).

So a save -> load round trip keeps every cell's class exactly, where a cell is free if its
occupancy is at most 20, occupied if at least 65, and unknown otherwise (including the
uncertain ones in between, which the trinary format cannot carry).

The pure codecs (PGM, YAML, pixel rules) are in ``map_codec``; this module adds files,
zip, PNG, npz and the ``OccupancyGrid`` side. Writes are atomic: a temporary file in the
target folder, fsync, then a rename. Readers have size limits and raise ``MapFileError``
naming the file and the problem.
"""

from __future__ import annotations

import io
import json
import os
import re
import secrets
import zipfile
import zlib
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import IO

import numpy as np
import numpy.typing as npt
from PIL import Image

from mapping.errors import MapFileError
from mapping.grid import GridConfig, OccupancyGrid
from mapping.map_codec import (
    FREE_THRESH,
    MAX_PIXELS,
    MAX_YAML_BYTES,
    OCCUPIED_THRESH,
    MapYaml,
    decode_pgm,
    decode_yaml,
    encode_pgm,
    encode_yaml,
    occupancy_from_pixels,
    shown,
    trinary_pixels,
)

__all__ = [
    "FREE_THRESH",
    "MAX_PIXELS",
    "MAX_YAML_BYTES",
    "OCCUPIED_THRESH",
    "MapFileError",
    "MapYaml",
    "atomic_write",
    "atomic_write_bytes",
    "decode_pgm",
    "decode_yaml",
    "encode_pgm",
    "encode_yaml",
    "grid_from_image",
    "load_map",
    "load_map_yaml",
    "load_npz",
    "load_pgm_yaml_bytes",
    "load_zip_bytes",
    "map_zip_bytes",
    "occupancy_from_pixels",
    "pgm_yaml_bytes",
    "png_bytes",
    "save_npz",
    "save_pgm_yaml",
    "save_png",
    "trinary_pixels",
]

NPZ_FORMAT = "amr-console-grid-1"


# --- atomic writes ---------------------------------------------------------------------------


def atomic_write(path: str | Path, write: Callable[[IO[bytes]], object]) -> None:
    """Write a file through ``write(fileobj)`` into a temp file beside it, then rename.

    A reader sees the old file or the new one, never half of it; a failed write leaves the
    old file and no temp file. The new file gets the usual permissions (0666 minus umask).
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(6)}.tmp")
    # Not tempfile.mkstemp: its 0600 mode would make saved maps private to this user.
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Atomically replace ``path`` with ``data``."""
    atomic_write(path, lambda f: f.write(data))


# --- grid <-> PGM+YAML, PNG -------------------------------------------------------------------


def _meta(grid: OccupancyGrid, image: str) -> MapYaml:
    return MapYaml(
        image, grid.resolution_m, grid.origin_x_m, grid.origin_y_m, 0.0, False, OCCUPIED_THRESH, FREE_THRESH
    )


def pgm_yaml_bytes(grid: OccupancyGrid, image_name: str = "map.pgm") -> tuple[bytes, bytes]:
    """(PGM bytes, YAML bytes) of the grid; the YAML's ``image`` is ``image_name``."""
    pgm = encode_pgm(trinary_pixels(grid.occupancy()), grid.resolution_m)
    return pgm, encode_yaml(_meta(grid, image_name))


#: The keep-out mask's YAML in a map zip (``map_zip_bytes`` ``extra``); loading a zip skips it.
KEEPOUT_YAML = "keepout.yaml"


def map_zip_bytes(grid: OccupancyGrid, stem: str = "map", extra: dict[str, bytes] | None = None) -> bytes:
    """A zip holding ``<stem>.pgm`` and ``<stem>.yaml`` (for a download), and the ``extra``
    files (name -> bytes; the console's download adds the keep-out mask's PGM+YAML)."""
    if not re.fullmatch(r"[A-Za-z0-9._\-]{1,64}", stem) or stem.startswith("."):
        raise ValueError(f"zip stem must be a plain file name, got {stem!r}")
    pgm, yml = pgm_yaml_bytes(grid, f"{stem}.pgm")
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        zf.writestr(f"{stem}.pgm", pgm)
        zf.writestr(f"{stem}.yaml", yml)
        for name, data in (extra or {}).items():
            zf.writestr(name, data)
    return buf.getvalue()


def save_pgm_yaml(grid: OccupancyGrid, pgm_path: str | Path, yaml_path: str | Path | None = None) -> None:
    """Write ``pgm_path`` and its YAML (default: same stem, ``.yaml``), each atomically.

    The YAML names the image relative to its own folder when both share one.
    """
    pgm_path = Path(pgm_path)
    yaml_path = Path(yaml_path) if yaml_path is not None else pgm_path.with_suffix(".yaml")
    same_dir = pgm_path.resolve().parent == yaml_path.resolve().parent
    image = pgm_path.name if same_dir else str(pgm_path.resolve())
    pgm, yml = pgm_yaml_bytes(grid, image)
    atomic_write_bytes(pgm_path, pgm)
    atomic_write_bytes(yaml_path, yml)


def png_bytes(grid: OccupancyGrid) -> bytes:
    """The trinary map image (same pixels as the PGM) as an 8-bit grey PNG."""
    buf = io.BytesIO()
    Image.fromarray(trinary_pixels(grid.occupancy()), mode="L").save(buf, format="PNG")
    return buf.getvalue()


def save_png(grid: OccupancyGrid, path: str | Path) -> None:
    """Write the trinary map image as PNG, atomically (pair it with a YAML to reload it)."""
    atomic_write_bytes(path, png_bytes(grid))


def _decode_image(
    data: bytes, where: str, max_pixels: int = MAX_PIXELS
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64] | None]:
    """Pixels ([h, w] or [h, w, 3], 0..255) and alpha (0..255, 255 opaque) of any image.

    The size is checked from the header, before any pixel is decoded."""
    if data.startswith((b"P5", b"P2")):
        px, _ = decode_pgm(data, max_pixels, where)
        return px.astype(np.float64), None
    try:
        with Image.open(io.BytesIO(data)) as img:
            w, h = img.size
            if w * h > max_pixels:
                raise MapFileError(f"{where}: {w} x {h} pixels exceed the limit of {max_pixels}")
            img.load()
            if img.mode in ("I;16", "I;16B", "I"):
                arr = np.asarray(img, dtype=np.float64)
                return arr * (255.0 / 65535.0), None
            has_alpha = img.mode in ("LA", "RGBA", "PA") or (img.mode == "P" and "transparency" in img.info)
            if img.mode in ("L", "LA"):
                grey = np.asarray(img.convert("L"), dtype=np.float64)
                alpha = np.asarray(img.getchannel("A"), dtype=np.float64) if img.mode == "LA" else None
                return grey, alpha
            rgba = np.asarray(img.convert("RGBA"), dtype=np.float64)
            return rgba[..., :3], (rgba[..., 3] if has_alpha else None)
    except MapFileError:
        raise
    # Pillow reports some corrupt files as SyntaxError (e.g. "broken PNG file").
    except (OSError, ValueError, SyntaxError, EOFError, zlib.error, Image.DecompressionBombError) as exc:
        raise MapFileError(f"{where}: cannot decode the image ({exc})") from exc


def grid_from_image(
    image: bytes,
    meta: MapYaml,
    config: GridConfig | None = None,
    where: str = "map image",
    max_pixels: int = MAX_PIXELS,
) -> OccupancyGrid:
    """An ``OccupancyGrid`` from image bytes and its YAML fields (nav2 load rules)."""
    if abs(meta.origin_yaw_rad) > 1e-9:
        raise MapFileError(f"{where}: origin yaw {meta.origin_yaw_rad:g} is not supported (only 0)")
    px, alpha = _decode_image(image, where, max_pixels)
    occ = occupancy_from_pixels(px, alpha, meta)
    try:
        return OccupancyGrid.from_occupancy(occ, meta.resolution_m, meta.origin_x_m, meta.origin_y_m, config)
    except ValueError as exc:
        raise MapFileError(f"{where}: {exc}") from exc


def load_pgm_yaml_bytes(image: bytes, yaml_bytes: bytes, config: GridConfig | None = None) -> OccupancyGrid:
    """Load from in-memory image + YAML bytes (e.g. an upload); the YAML's ``image`` is ignored."""
    return grid_from_image(image, decode_yaml(yaml_bytes), config)


def load_zip_bytes(
    data: bytes, config: GridConfig | None = None, max_pixels: int = MAX_PIXELS
) -> OccupancyGrid:
    """Load a zip holding one map ``.yaml`` and the image it names (as ``map_zip_bytes``
    writes; a ``keepout.yaml`` beside it, a keep-out mask, is not the map and is skipped).

    ``max_pixels`` caps the image (checked from its header before decoding)."""
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as zf:
            names = zf.namelist()
            yamls = [
                n for n in names if n.endswith((".yaml", ".yml")) and n.rpartition("/")[2] != KEEPOUT_YAML
            ]
            if len(yamls) != 1:
                raise MapFileError(f"map zip: expected one .yaml, found {len(yamls)}")
            info = zf.getinfo(yamls[0])
            if info.file_size > MAX_YAML_BYTES:
                raise MapFileError("map zip: YAML too large")
            meta = decode_yaml(zf.read(info), f"map zip: {yamls[0]}")
            folder = yamls[0].rpartition("/")[0]
            image_name = f"{folder}/{meta.image}" if folder else meta.image
            if image_name not in names:
                raise MapFileError(f"map zip: image {shown(meta.image)} named by the YAML is missing")
            img_info = zf.getinfo(image_name)
            if img_info.file_size > 2 * max_pixels + 4096:
                raise MapFileError("map zip: image too large")
            where = f"map zip: {shown(image_name)[1:-1]}"
            return grid_from_image(zf.read(img_info), meta, config, where, max_pixels)
    except MapFileError:
        raise
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError) as exc:
        raise MapFileError(f"map zip: not a zip file or corrupt ({exc})") from exc
    except (NotImplementedError, RuntimeError) as exc:  # unknown compression, encryption
        raise MapFileError(f"map zip: unsupported ({exc})") from exc


def _read(path: Path, limit: int) -> bytes:
    try:
        size = path.stat().st_size
        if size > limit:
            raise MapFileError(f"{path}: {size} bytes exceed the limit of {limit}")
        return path.read_bytes()
    except OSError as exc:
        raise MapFileError(f"{path}: cannot read ({exc.strerror or exc})") from exc


def load_map_yaml(yaml_path: str | Path, config: GridConfig | None = None) -> OccupancyGrid:
    """Load a map_server YAML and the image it names (relative to the YAML's folder).

    Raises:
        MapFileError: unreadable, malformed, truncated or unsupported files.
    """
    yaml_path = Path(yaml_path)
    meta = decode_yaml(_read(yaml_path, MAX_YAML_BYTES), str(yaml_path))
    image_path = Path(meta.image) if meta.image.startswith("/") else yaml_path.parent / meta.image
    return grid_from_image(_read(image_path, 2 * MAX_PIXELS + 4096), meta, config, str(image_path))


# --- npz ------------------------------------------------------------------------------------


def save_npz(grid: OccupancyGrid, path: str | Path) -> None:
    """Raw log-odds, the known mask and metadata (geometry, version, grid config), atomically."""
    meta = {
        "format": NPZ_FORMAT,
        "resolution_m": grid.resolution_m,
        "origin_x_m": grid.origin_x_m,
        "origin_y_m": grid.origin_y_m,
        "version": grid.version,
        "dropped_points": grid.dropped_points,
        "config": asdict(grid.config),
    }
    arrays = {"logodds": grid.logodds, "known": grid.known_mask(), "meta": np.array(json.dumps(meta))}
    atomic_write(path, lambda f: np.savez_compressed(f, **arrays))  # type: ignore[arg-type]


def load_npz(path: str | Path, config: GridConfig | None = None) -> OccupancyGrid:
    """Load a ``save_npz`` file; ``config`` (else the stored one) gives the sensor model.

    Raises:
        MapFileError: not our npz, missing arrays, or inconsistent shapes.
    """
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = {"logodds", "known", "meta"} - set(z.files)
            if missing:
                raise MapFileError(f"{path}: missing arrays {sorted(missing)}")
            # Check the declared sizes before inflating anything (zipfile enforces them).
            for name in ("logodds", "known", "meta"):
                size = z.zip.getinfo(f"{name}.npy").file_size
                if size > 4 * MAX_PIXELS + 4096:
                    raise MapFileError(f"{path}: array {shown(name)} of {size} bytes exceeds the limit")
            meta = json.loads(str(z["meta"]))
            logodds, known = z["logodds"], z["known"]
    except MapFileError:
        raise
    except Exception as exc:
        # A corrupt npz can fail in the zip layer, zlib, numpy's header parser (even
        # tokenize.TokenError) or the JSON; all of them mean the same to the caller.
        raise MapFileError(f"{path}: not a readable npz map ({type(exc).__name__}: {exc})") from exc
    if not isinstance(meta, dict) or meta.get("format") != NPZ_FORMAT:
        raise MapFileError(f"{path}: not an {NPZ_FORMAT} file")
    if logodds.ndim != 2 or logodds.shape != known.shape or logodds.dtype.kind != "f":
        raise MapFileError(f"{path}: log-odds {logodds.shape} and known {known.shape} do not match")
    if logodds.size > MAX_PIXELS:
        raise MapFileError(f"{path}: {logodds.size} cells exceed the limit of {MAX_PIXELS}")
    try:
        if config is None:
            stored = dict(meta["config"])
            config = GridConfig(**{**stored, "width_cells": 1, "height_cells": 1})
        grid = OccupancyGrid.from_logodds(
            logodds,
            known,
            float(meta["resolution_m"]),
            float(meta["origin_x_m"]),
            float(meta["origin_y_m"]),
            config,
        )
        grid.version = int(meta["version"])
        grid.dropped_points = int(meta["dropped_points"])
    except (KeyError, TypeError, ValueError) as exc:
        raise MapFileError(f"{path}: bad metadata ({exc})") from exc
    return grid


def load_map(path: str | Path, config: GridConfig | None = None) -> OccupancyGrid:
    """Load any map we write: ``.yaml``/``.yml``, ``.npz``, or an image with a same-stem YAML."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix in (".yaml", ".yml"):
        return load_map_yaml(path, config)
    if suffix == ".npz":
        return load_npz(path, config)
    for ext in (".yaml", ".yml"):
        side = path.with_suffix(ext)
        if side.is_file():
            return load_map_yaml(side, config)
    raise MapFileError(f"{path}: an image needs its YAML (resolution, origin); none found beside it")
