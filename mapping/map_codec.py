"""Sans-I/O codecs of the ROS map_server / nav2 map format: PGM (P5), the map YAML, and
nav2's rules between image pixels and occupancy (trinary save; trinary/scale/raw load,
``negate``, alpha). File handling and the ``OccupancyGrid`` side live in ``mapfiles``.

Decoders have size limits and raise ``MapFileError`` saying what is wrong and where.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
import yaml

from mapping.errors import MapFileError

FREE_THRESH = 0.196
OCCUPIED_THRESH = 0.65
#: Largest map image accepted (pixels), and largest YAML (bytes).
MAX_PIXELS = 64_000_000
MAX_YAML_BYTES = 64 * 1024
#: Accepted map resolution (m per cell) and origin coordinates (m, absolute).
MIN_RESOLUTION_M = 0.001
MAX_RESOLUTION_M = 10.0
MAX_ABS_ORIGIN_M = 100_000.0
#: Quoted input values in error messages are cut to this many characters.
MAX_SHOWN_CHARS = 60

MapMode = Literal["trinary", "scale", "raw"]
UInt8Array = npt.NDArray[np.uint8]
Int8Array = npt.NDArray[np.int8]


@dataclass(frozen=True, slots=True)
class MapYaml:
    """The fields of a map_server YAML (``image`` as written, not resolved)."""

    image: str
    resolution_m: float
    origin_x_m: float
    origin_y_m: float
    origin_yaw_rad: float
    negate: bool
    occupied_thresh: float
    free_thresh: float
    mode: MapMode = "trinary"


# --- trinary image <-> occupancy --------------------------------------------------------------


def trinary_pixels(
    occupancy: npt.ArrayLike, free_thresh: float = FREE_THRESH, occupied_thresh: float = OCCUPIED_THRESH
) -> UInt8Array:
    """nav2's trinary save rule; returns the image (top row = highest-y map row)."""
    occ = np.asarray(occupancy).astype(np.int16)
    free_max = int(np.rint(free_thresh * 100))
    occ_min = int(np.rint(occupied_thresh * 100))
    known = (occ >= 0) & (occ <= 100)
    px = np.full(occ.shape, 205, dtype=np.uint8)
    px[known & (occ <= free_max)] = 254
    px[known & (occ >= occ_min)] = 0
    return np.ascontiguousarray(px[::-1])


def occupancy_from_pixels(pixels: npt.ArrayLike, alpha: npt.ArrayLike | None, meta: MapYaml) -> Int8Array:
    """nav2's load rules: grey/colour image -> int8 occupancy with row 0 = lowest y.

    ``pixels`` is [h, w] (grey) or [h, w, 3] (RGB) scaled to 0..255; ``alpha`` is [h, w]
    with 255 = opaque, or None.
    """
    px = np.asarray(pixels, dtype=np.float64)
    # nav2 averages R, G and B; a grey image has three equal channels.
    channels = [px, px, px] if px.ndim == 2 else [px[..., i] for i in range(px.shape[-1])]
    a = None if alpha is None else np.asarray(alpha, dtype=np.float64)
    if meta.mode == "trinary" and a is not None:
        channels.append(a)  # nav2 averages opacity in with the colour in trinary mode
    shade: npt.NDArray[np.float64] = np.stack(channels).mean(axis=0) / 255.0
    occ_p = shade if meta.negate else 1.0 - shade
    out = np.full(shade.shape, -1, dtype=np.int8)
    if meta.mode == "trinary":
        out[occ_p > meta.occupied_thresh] = 100
        out[occ_p < meta.free_thresh] = 0
    elif meta.mode == "scale":
        span = meta.occupied_thresh - meta.free_thresh
        val = np.rint((occ_p - meta.free_thresh) / span * 100.0)
        mid = (occ_p >= meta.free_thresh) & (occ_p <= meta.occupied_thresh)
        out[mid] = val[mid].astype(np.int8)
        out[occ_p > meta.occupied_thresh] = 100
        out[occ_p < meta.free_thresh] = 0
        if a is not None:
            out[a < 255] = -1
    else:  # raw
        raw = np.rint(shade * 255.0)
        ok = raw <= 100
        out[ok] = raw[ok].astype(np.int8)
    return np.ascontiguousarray(out[::-1])


# --- PGM codec (binary P5, sans-I/O) -------------------------------------------------------------


def encode_pgm(pixels: npt.ArrayLike, resolution_m: float | None = None) -> bytes:
    """Binary PGM (P5, maxval 255) of a uint8 [h, w] image, map_saver's header layout."""
    px = np.ascontiguousarray(np.asarray(pixels, dtype=np.uint8))
    if px.ndim != 2:
        raise ValueError(f"PGM needs a 2-D image, got shape {px.shape}")
    h, w = px.shape
    comment = f"# CREATOR: amr-console {resolution_m:.3f} m/pix\n" if resolution_m is not None else ""
    return f"P5\n{comment}{w} {h}\n255\n".encode("ascii") + px.tobytes()


_WS = b" \t\r\n\v\f"


def decode_pgm(data: bytes, max_pixels: int = MAX_PIXELS, where: str = "PGM") -> tuple[UInt8Array, int]:
    """Parse a binary PGM (P5) into ([h, w] uint8 scaled to 0..255, maxval).

    Raises:
        MapFileError: not a P5 PGM, a bad or oversized header, or truncated pixel data.
    """
    if not data.startswith(b"P5"):
        kind = (
            "ASCII PGM (P2) is not supported" if data.startswith(b"P2") else "not a binary PGM (no P5 magic)"
        )
        raise MapFileError(f"{where}: {kind}")
    pos = 2
    fields: list[int] = []
    while len(fields) < 3:
        if pos >= len(data) or pos > 4096:
            raise MapFileError(f"{where}: truncated or oversized header")
        c = data[pos : pos + 1]
        if c[0] in _WS:
            pos += 1
        elif c == b"#":
            end = data.find(b"\n", pos)
            if end < 0:
                raise MapFileError(f"{where}: truncated header comment")
            pos = end + 1
        else:
            m = re.match(rb"[0-9]{1,9}", data[pos:])
            if m is None:
                raise MapFileError(f"{where}: header field is not a number at byte {pos}")
            fields.append(int(m.group()))
            pos += len(m.group())
    if pos >= len(data) or data[pos] not in _WS:
        raise MapFileError(f"{where}: missing whitespace after the header")
    pos += 1
    w, h, maxval = fields
    if w < 1 or h < 1:
        raise MapFileError(f"{where}: empty image ({w} x {h})")
    if w * h > max_pixels:
        raise MapFileError(f"{where}: {w} x {h} pixels exceed the limit of {max_pixels}")
    if not 1 <= maxval <= 65535:
        raise MapFileError(f"{where}: maxval {maxval} outside 1..65535")
    size = 1 if maxval < 256 else 2
    need = w * h * size
    body = data[pos : pos + need]
    if len(body) < need:
        raise MapFileError(f"{where}: truncated pixel data: expected {need} bytes, got {len(body)}")
    raw = np.frombuffer(body, dtype=np.uint8 if size == 1 else ">u2").reshape(h, w)
    if (raw > maxval).any():
        raise MapFileError(f"{where}: pixel values above maxval {maxval}")
    if maxval == 255:
        return raw.astype(np.uint8), maxval
    return np.rint(raw.astype(np.float64) * (255.0 / maxval)).astype(np.uint8), maxval


# --- YAML ---------------------------------------------------------------------------------


def _yaml_scalar(text: str) -> str:
    return text if re.fullmatch(r"[A-Za-z0-9._/\-]+", text) else json.dumps(text)


def _yaml_float(value: float) -> str:
    """Shortest round-trip form that YAML 1.1 readers (PyYAML) also parse as a float:
    they need a dot in the mantissa, so ``5e-324`` is written ``5.0e-324``."""
    text = repr(float(value))
    if "e" in text and "." not in text:
        mantissa, exponent = text.split("e")
        text = f"{mantissa}.0e{exponent}"
    return text


def encode_yaml(meta: MapYaml) -> bytes:
    """The map YAML in nav2's key order (floats written exactly, so origins round-trip)."""
    lines = [
        f"image: {_yaml_scalar(meta.image)}",
        f"mode: {meta.mode}",
        f"resolution: {_yaml_float(meta.resolution_m)}",
        "origin: ["
        + ", ".join(_yaml_float(v) for v in (meta.origin_x_m, meta.origin_y_m, meta.origin_yaw_rad))
        + "]",
        f"negate: {int(meta.negate)}",
        f"occupied_thresh: {_yaml_float(meta.occupied_thresh)}",
        f"free_thresh: {_yaml_float(meta.free_thresh)}",
    ]
    return ("\n".join(lines) + "\n").encode("utf-8")


def shown(value: Any, limit: int = MAX_SHOWN_CHARS) -> str:
    """``repr(value)`` cut to ``limit`` characters: error messages never echo big input."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


class _NoAliasLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that refuses anchors and aliases ("billion laughs")."""

    def compose_node(self, parent: Any, index: Any) -> Any:
        event = self.peek_event()  # type: ignore[no-untyped-call]
        if isinstance(event, yaml.AliasEvent):
            raise yaml.YAMLError("aliases are not allowed")
        if getattr(event, "anchor", None) is not None:
            raise yaml.YAMLError("anchors are not allowed")
        return super().compose_node(parent, index)


def _number(doc: dict[str, Any], key: str, where: str) -> float:
    value = doc[key]
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise MapFileError(f"{where}: {key}: expected a finite number, got {shown(value)}")
    return float(value)


def decode_yaml(data: bytes, where: str = "map YAML") -> MapYaml:
    """Parse and check a map_server YAML.

    Raises:
        MapFileError: invalid YAML, a missing or malformed key (named in the message).
    """
    if len(data) > MAX_YAML_BYTES:
        raise MapFileError(f"{where}: larger than {MAX_YAML_BYTES} bytes")
    try:
        doc = yaml.load(data.decode("utf-8"), Loader=_NoAliasLoader)
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise MapFileError(f"{where}: not valid YAML ({shown(str(exc), 200)[1:-1]})") from exc
    if not isinstance(doc, dict):
        raise MapFileError(f"{where}: expected a mapping of keys, got {type(doc).__name__}")
    for key in ("image", "resolution", "origin", "negate", "occupied_thresh", "free_thresh"):
        if key not in doc:
            raise MapFileError(f"{where}: {key}: missing")
    image = doc["image"]
    if not isinstance(image, str) or not image:
        raise MapFileError(f"{where}: image: expected a non-empty path, got {shown(image)}")
    resolution = _number(doc, "resolution", where)
    if not MIN_RESOLUTION_M <= resolution <= MAX_RESOLUTION_M:
        span = f"{MIN_RESOLUTION_M:g}..{MAX_RESOLUTION_M:g} m"
        raise MapFileError(f"{where}: resolution: must be within {span}, got {resolution:g}")
    origin = doc["origin"]
    if not isinstance(origin, list) or len(origin) != 3:
        raise MapFileError(f"{where}: origin: expected [x, y, yaw], got {shown(origin)}")
    ox, oy, yaw = (_number({"origin": v}, "origin", where) for v in origin)
    if abs(ox) > MAX_ABS_ORIGIN_M or abs(oy) > MAX_ABS_ORIGIN_M:
        raise MapFileError(f"{where}: origin: x and y must be within +-{MAX_ABS_ORIGIN_M:g} m")
    negate = doc["negate"]
    if isinstance(negate, bool) or negate in (0, 1):
        negate_b = bool(negate)
    else:
        raise MapFileError(f"{where}: negate: expected 0 or 1, got {shown(negate)}")
    occ_t = _number(doc, "occupied_thresh", where)
    free_t = _number(doc, "free_thresh", where)
    if not 0.0 <= free_t <= occ_t <= 1.0:
        raise MapFileError(f"{where}: free_thresh/occupied_thresh: need 0 <= free <= occupied <= 1")
    mode = doc.get("mode", "trinary")
    if mode not in ("trinary", "scale", "raw"):
        raise MapFileError(f"{where}: mode: expected trinary, scale or raw, got {shown(mode)}")
    return MapYaml(image, resolution, ox, oy, yaw, negate_b, occ_t, free_t, mode)
