"""The simulated cameras: a column raycast of the occupancy world, and the frame code.

``render(world, pose, mount)`` draws what a camera on the robot sees: one ray per image
column (``sim.raycast``, numba) gives the distance to the first wall; the wall spans the rows
between the floor and ``WALL_HEIGHT_M`` at that distance, coloured by distance and by which
way the wall faces (x- or y-facing cell sides), with a dark seam every metre along the wall
so motion is visible. Above it is the ceiling and below it the floor, both shaded towards
the horizon. The terrain pitch (``World.attitude``) moves the horizon, so the picture tilts
on the threshold ramp. Everything is a pure function of (world, pose, mount): deterministic.

The three mounts (``MOUNTS``, camera n = ``MOUNTS[n - 1]``), in the robot frame (REP-103):

| n | name | position (x, y, z) m | looks | horizontal FOV |
| --- | --- | --- | --- | --- |
| 1 | ``front`` | (0.45, 0, 0.30) | forward | 70 deg |
| 2 | ``rear`` | (-0.45, 0, 0.30) | backward | 70 deg |
| 3 | ``mast`` | (0.0, 0, 1.10) | forward, from the mast above the body | 100 deg |

The frame code (``draw_code``/``read_code``): the capture time (wall clock, ms mod 2^32),
the camera number and a check byte as 48 black/white cells of ``CODE_CELL_PX`` pixels in
the top-left corner (``CODE_COLS`` x ``CODE_ROWS``, row-major, most significant bit first),
so the glass-to-glass latency can be read back from a displayed frame after lossy coding.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from numba import njit

from mapping.types import Pose2D
from sim.world import World

WIDTH_PX = 640
HEIGHT_PX = 480
WALL_HEIGHT_M = 2.2
MAX_RANGE_M = 40.0
CODE_CELL_PX = 10
CODE_COLS = 12
CODE_ROWS = 4
CODE_BITS = CODE_COLS * CODE_ROWS
_CHECK_XOR = 0x5A

RgbImage = npt.NDArray[np.uint8]


@dataclass(frozen=True, slots=True)
class CameraMount:
    """A camera on the robot: position in the robot frame, yaw, horizontal field of view."""

    name: str
    x_m: float
    y_m: float
    z_m: float
    yaw_rad: float
    hfov_rad: float


MOUNTS: tuple[CameraMount, ...] = (
    CameraMount("front", 0.45, 0.0, 0.30, 0.0, math.radians(70.0)),
    CameraMount("rear", -0.45, 0.0, 0.30, math.pi, math.radians(70.0)),
    CameraMount("mast", 0.0, 0.0, 1.10, 0.0, math.radians(100.0)),
)


def mount(camera: int) -> CameraMount:
    """The mount of camera 1..3."""
    if camera not in (1, 2, 3):
        raise ValueError(f"camera must be 1..3, got {camera}")
    return MOUNTS[camera - 1]


class CameraRenderer:
    """Renders frames of one world; caches the per-column geometry and the backgrounds."""

    def __init__(self, world: World, width_px: int = WIDTH_PX, height_px: int = HEIGHT_PX) -> None:
        if width_px < CODE_COLS * CODE_CELL_PX or height_px < CODE_ROWS * CODE_CELL_PX:
            raise ValueError("image too small for the frame code")
        self.world = world
        self.width_px = width_px
        self.height_px = height_px
        self._rows = np.arange(height_px, dtype=np.float64)[:, None]
        self._backgrounds: dict[int, RgbImage] = {}

    def focal_px(self, m: CameraMount) -> float:
        return (self.width_px / 2.0) / math.tan(m.hfov_rad / 2.0)

    def column_offsets_rad(self, m: CameraMount) -> npt.NDArray[np.float64]:
        """Each column's ray angle relative to the optical axis (column 0 = leftmost = +)."""
        cols = np.arange(self.width_px, dtype=np.float64) + 0.5
        result: npt.NDArray[np.float64] = np.arctan2(self.width_px / 2.0 - cols, self.focal_px(m))
        return result

    def column_depths_m(self, pose: Pose2D, m: CameraMount) -> tuple[npt.NDArray[np.float64], ...]:
        """(perpendicular depth, hit x, hit y, ray distance) per column; ``inf`` depth: no wall."""
        cx, cy = _camera_xy(pose, m)
        offsets = self.column_offsets_rad(m)
        angles = pose.theta_rad + m.yaw_rad + offsets
        dist = self.world.raycast(cx, cy, angles, MAX_RANGE_M)
        depth = dist * np.cos(offsets)
        with np.errstate(invalid="ignore"):
            hx = cx + dist * np.cos(angles)
            hy = cy + dist * np.sin(angles)
        return depth, hx, hy, dist

    def render(self, pose: Pose2D, camera: int) -> RgbImage:
        """The 640x480 RGB frame camera ``camera`` sees from the robot at ``pose`` (no code)."""
        m = mount(camera)
        h = self.height_px
        f = self.focal_px(m)
        pitch, _roll = self.world.attitude(pose.x_m, pose.y_m, pose.theta_rad)
        # Positive pitch is nose down: a forward camera sees the horizon higher in the image,
        # a backward one lower.
        cam_pitch = pitch * math.cos(m.yaw_rad)
        horizon = round(h / 2.0 - f * math.tan(cam_pitch))
        horizon = min(max(horizon, 0), h)
        depth, hx, hy, _ = self.column_depths_m(pose, m)
        hit = np.isfinite(depth) & (depth > 1e-3)
        safe = np.where(hit, depth, 1.0)
        top = np.where(hit, horizon - f * (WALL_HEIGHT_M - m.z_m) / safe, horizon)
        bottom = np.where(hit, horizon + f * m.z_m / safe, horizon)
        colour = self._wall_colours(safe, hx, hy)
        img = self._background(horizon).copy()
        # Wall rows: from ceil(top) to ceil(bottom) - 1, clipped to the image.
        r0 = np.clip(np.ceil(top), 0, h).astype(np.int64)
        r1 = np.clip(np.ceil(bottom), 0, h).astype(np.int64)
        fill_walls(img, np.where(hit, r0, 0), np.where(hit, r1, 0), colour)
        return img

    def _wall_colours(
        self, depth: npt.NDArray[np.float64], hx: npt.NDArray[np.float64], hy: npt.NDArray[np.float64]
    ) -> npt.NDArray[np.uint8]:
        res = self.world.resolution_m
        with np.errstate(invalid="ignore"):
            fx = (hx - self.world.origin_x_m) / res
            fy = (hy - self.world.origin_y_m) / res
            dx = np.abs(fx - np.round(fx))
            dy = np.abs(fy - np.round(fy))
        x_face = dx < dy  # the ray entered through a cell side of constant x
        base = np.where(x_face[:, None], np.array([205.0, 172.0, 120.0]), np.array([140.0, 165.0, 205.0]))
        along = np.where(x_face, hy, hx)
        with np.errstate(invalid="ignore"):
            seam = np.nan_to_num(np.mod(along, 1.0)) < 0.05
        shade = np.clip(1.0 / (1.0 + depth / 4.0), 0.12, 1.0) * np.where(seam, 0.55, 1.0)
        result: npt.NDArray[np.uint8] = np.clip(base * shade[:, None], 0, 255).astype(np.uint8)
        return result

    def _background(self, horizon: int) -> RgbImage:
        bg = self._backgrounds.get(horizon)
        if bg is None:
            h, w = self.height_px, self.width_px
            bg = np.empty((h, w, 3), dtype=np.uint8)
            if horizon > 0:  # ceiling: darker at the top, lighter towards the horizon
                t = np.linspace(0.0, 1.0, horizon)[:, None]
                bg[:horizon] = (np.array([40.0, 42.0, 48.0]) + t * np.array([60.0, 60.0, 60.0]))[:, None, :]
            if horizon < h:  # floor: dark far away (at the horizon), lighter near the robot
                t = np.linspace(0.0, 1.0, h - horizon)[:, None]
                bg[horizon:] = (np.array([70.0, 60.0, 50.0]) + t * np.array([110.0, 90.0, 70.0]))[:, None, :]
            self._backgrounds[horizon] = bg
        return bg


@njit(cache=True, nogil=True)
def fill_walls(
    img: npt.NDArray[np.uint8],
    row0: npt.NDArray[np.int64],
    row1: npt.NDArray[np.int64],
    colour: npt.NDArray[np.uint8],
) -> None:
    """Paint rows ``row0[c]`` .. ``row1[c] - 1`` of each column ``c`` in its wall colour."""
    for c in range(img.shape[1]):
        for r in range(row0[c], row1[c]):
            img[r, c, 0] = colour[c, 0]
            img[r, c, 1] = colour[c, 1]
            img[r, c, 2] = colour[c, 2]


def _camera_xy(pose: Pose2D, m: CameraMount) -> tuple[float, float]:
    c, s = math.cos(pose.theta_rad), math.sin(pose.theta_rad)
    return pose.x_m + c * m.x_m - s * m.y_m, pose.y_m + s * m.x_m + c * m.y_m


# ------------------------------------------------------------------ frame code


def code_bits(stamp_ms: int, camera: int) -> list[int]:
    """The 48 bits of a frame code: stamp (ms mod 2^32), camera, check byte; MSB first."""
    stamp = stamp_ms % 2**32
    data = [(stamp >> 24) & 0xFF, (stamp >> 16) & 0xFF, (stamp >> 8) & 0xFF, stamp & 0xFF, camera & 0xFF]
    data.append((sum(data) & 0xFF) ^ _CHECK_XOR)
    return [(byte >> (7 - i)) & 1 for byte in data for i in range(8)]


def draw_code(img: RgbImage, stamp_ms: int, camera: int) -> None:
    """Draw the frame code into the top-left corner of ``img`` (in place)."""
    c = CODE_CELL_PX
    cells = np.array(code_bits(stamp_ms, camera), dtype=np.uint8).reshape(CODE_ROWS, CODE_COLS) * 255
    img[: CODE_ROWS * c, : CODE_COLS * c] = np.kron(cells, np.ones((c, c), dtype=np.uint8))[:, :, None]


def read_code(img: npt.NDArray[np.uint8], scale: float = 1.0) -> tuple[int, int] | None:
    """(stamp_ms mod 2^32, camera) from a frame's code, or None when the check fails.

    ``img`` is RGB (or grey); each cell is read at its centre. ``scale``: the picture's size
    over the rendered size (0.25 for a 640x480 frame sent at 160x120, where the cells are
    2.5 px: the pixel under each centre still lies wholly inside its cell).
    """
    c = CODE_CELL_PX
    grey = img if img.ndim == 2 else img[:, :, :3].mean(axis=2)
    ys = [int((r * c + c / 2) * scale) for r in range(CODE_ROWS)]
    xs = [int((k * c + c / 2) * scale) for k in range(CODE_COLS)]
    centres = grey[np.ix_(ys, xs)]
    bits = (centres.reshape(-1) >= 128).astype(int).tolist()
    data = [int("".join(map(str, bits[i : i + 8])), 2) for i in range(0, CODE_BITS, 8)]
    if (sum(data[:5]) & 0xFF) ^ _CHECK_XOR != data[5]:
        return None
    stamp = (data[0] << 24) | (data[1] << 16) | (data[2] << 8) | data[3]
    return stamp, data[4]
