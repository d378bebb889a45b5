"""In-memory map files for the HTTP API: PGM+YAML (ROS map_server trinary), PNG, zip.

The conventions are map_server's (docs/http-api.md): cells 0 -> 254 (free), 100 -> 0
(occupied), unknown -> 205; YAML ``negate: 0``, ``occupied_thresh: 0.65``,
``free_thresh: 0.196`` (so grey 205 reloads as unknown), ``mode: trinary``, ``origin`` the
lower-left corner ``[x, y, yaw]``. Image row 0 is the map's highest-y row, so rows flip.

Upload: a zip holding exactly one ``.yaml`` and the image it names (``.pgm`` or ``.png``),
loaded back with the same rules. Everything is size-limited and every refusal is a
:class:`MapFileError` with a reason the API returns as a 4xx.
"""

from __future__ import annotations

import io
import math
import posixpath
import zipfile
import zlib
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import yaml
from PIL import Image

Int8Grid = npt.NDArray[np.int8]

FREE_THRESH = 0.196
OCCUPIED_THRESH = 0.65
MAX_UPLOAD_BYTES = 32 * 1024 * 1024
MAX_CELLS = 25_000_000


class MapFileError(ValueError):
    """An uploaded map that cannot be used (the message says why)."""


@dataclass(frozen=True, slots=True)
class LoadedMap:
    """An occupancy map read from files: int8 [h, w], row 0 = lowest y."""

    occupancy: Int8Grid
    resolution_m: float
    origin_x_m: float
    origin_y_m: float


def _grey(occ: Int8Grid) -> npt.NDArray[np.uint8]:
    grey = np.full(occ.shape, 205, dtype=np.uint8)
    grey[(occ >= 0) & (occ <= round(FREE_THRESH * 100))] = 254
    grey[occ >= round(OCCUPIED_THRESH * 100)] = 0
    return np.ascontiguousarray(grey[::-1])  # image row 0 = highest y


def pgm_bytes(occ: Int8Grid, resolution_m: float) -> bytes:
    h, w = occ.shape
    head = f"P5\n# CREATOR: amr-console {resolution_m:.3f} m/pix\n{w} {h}\n255\n".encode()
    return head + _grey(occ).tobytes()


def yaml_bytes(image: str, resolution_m: float, origin_x_m: float, origin_y_m: float) -> bytes:
    return (
        f"image: {image}\nmode: trinary\nresolution: {resolution_m!r}\n"
        f"origin: [{origin_x_m!r}, {origin_y_m!r}, 0.0]\nnegate: 0\n"
        f"occupied_thresh: {OCCUPIED_THRESH}\nfree_thresh: {FREE_THRESH}\n"
    ).encode()


def png_bytes(occ: Int8Grid) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(_grey(occ), mode="L").save(buf, format="PNG")
    return buf.getvalue()


def zip_bytes(occ: Int8Grid, resolution_m: float, origin_x_m: float, origin_y_m: float) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("map.pgm", pgm_bytes(occ, resolution_m))
        z.writestr("map.yaml", yaml_bytes("map.pgm", resolution_m, origin_x_m, origin_y_m))
    return buf.getvalue()


def _num(doc: dict[str, object], key: str) -> float:
    value = doc.get(key)
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise MapFileError(f"map YAML: {key!r} must be a number, got {value!r}")
    return float(value)


def load_zip(payload: bytes) -> LoadedMap:
    """Read a PGM+YAML (or PNG+YAML) zip.

    Raises:
        MapFileError: not a zip, not exactly one YAML, the image missing, bad keys, an
            image that is too large or unreadable.
    """
    if len(payload) > MAX_UPLOAD_BYTES:
        raise MapFileError(f"upload exceeds {MAX_UPLOAD_BYTES} bytes")
    try:
        z = zipfile.ZipFile(io.BytesIO(payload))
    except (zipfile.BadZipFile, ValueError) as exc:
        raise MapFileError("not a zip file (expected a zip holding a .yaml and its .pgm)") from exc
    with z:
        infos = {i.filename: i for i in z.infolist() if not i.is_dir()}
        yamls = [n for n in infos if n.lower().endswith((".yaml", ".yml"))]
        if len(yamls) != 1:
            raise MapFileError(f"the zip must hold exactly one .yaml file, found {len(yamls)}")
        try:
            doc = yaml.safe_load(_read(z, infos[yamls[0]], 64 * 1024))
        except yaml.YAMLError as exc:
            raise MapFileError(f"map YAML is not valid YAML: {exc}") from exc
        if not isinstance(doc, dict):
            raise MapFileError("map YAML must be a mapping with image, resolution, origin")
        image = doc.get("image")
        if not isinstance(image, str) or not image:
            raise MapFileError("map YAML: 'image' must name the image file")
        name = posixpath.normpath(posixpath.join(posixpath.dirname(yamls[0]), image))
        if name not in infos:
            raise MapFileError(f"the image {image!r} named in the YAML is not in the zip")
        res = _num(doc, "resolution")
        if res <= 0:
            raise MapFileError("map YAML: 'resolution' must be positive")
        origin = doc.get("origin")
        if not isinstance(origin, list) or len(origin) != 3:
            raise MapFileError("map YAML: 'origin' must be [x, y, yaw]")
        ox, oy, _ = (_num({"origin": v}, "origin") for v in origin)
        negate = doc.get("negate", 0)
        if negate not in (0, 1, True, False):
            raise MapFileError("map YAML: 'negate' must be 0 or 1")
        occ_th = _num(doc, "occupied_thresh") if "occupied_thresh" in doc else OCCUPIED_THRESH
        free_th = _num(doc, "free_thresh") if "free_thresh" in doc else FREE_THRESH
        mode = doc.get("mode", "trinary")
        if mode != "trinary":
            raise MapFileError(f"map YAML: only mode 'trinary' is supported, got {mode!r}")
        data = _read(z, infos[name], MAX_UPLOAD_BYTES)
    try:
        with Image.open(io.BytesIO(data)) as img:
            if img.width * img.height > MAX_CELLS:
                raise MapFileError(f"image of {img.width}x{img.height} exceeds {MAX_CELLS} cells")
            pixels = np.asarray(img.convert("L"), dtype=np.float64)
    except (OSError, Image.DecompressionBombError) as exc:
        raise MapFileError(f"cannot read the image {image!r}: {exc}") from exc
    shade = pixels / 255.0
    p = shade if negate else 1.0 - shade
    occ = np.full(p.shape, -1, dtype=np.int8)
    occ[p > occ_th] = 100
    occ[p < free_th] = 0
    return LoadedMap(np.ascontiguousarray(occ[::-1]), res, ox, oy)


def _read(z: zipfile.ZipFile, info: zipfile.ZipInfo, limit: int) -> bytes:
    if info.file_size > limit:
        raise MapFileError(f"{info.filename} is larger than {limit} bytes")
    try:
        with z.open(info) as f:
            data = f.read(limit + 1)
    except (zipfile.BadZipFile, RuntimeError, NotImplementedError, EOFError, OSError, zlib.error) as exc:
        raise MapFileError(f"cannot read {info.filename} from the zip: {exc}") from exc
    if len(data) > limit:
        raise MapFileError(f"{info.filename} is larger than {limit} bytes")
    return data
