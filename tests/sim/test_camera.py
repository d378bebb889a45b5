"""The simulated cameras: known geometry gives known columns; deterministic; mounts differ."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mapping.types import Pose2D
from sim.camera import (
    CODE_CELL_PX,
    HEIGHT_PX,
    MOUNTS,
    WALL_HEIGHT_M,
    WIDTH_PX,
    CameraRenderer,
    code_bits,
    draw_code,
    mount,
    read_code,
)
from sim.world import box_world, corridor_office_world


def test_centre_column_sees_the_wall_at_its_distance_and_height() -> None:
    world = box_world(10.0, 10.0)  # walls are the border cells: the inner face of x = 9.95
    r = CameraRenderer(world)
    pose = Pose2D(5.0, 5.0, 0.0)
    m = mount(1)
    depth, _hx, _hy, _ = r.column_depths_m(pose, m)
    centre = WIDTH_PX // 2
    # The front camera sits 0.45 m ahead of the robot centre; the wall face is at x = 9.95.
    assert depth[centre] == pytest.approx(9.95 - 5.45, abs=1e-6)
    img = r.render(pose, 1)
    f = r.focal_px(m)
    top = HEIGHT_PX / 2 - f * (WALL_HEIGHT_M - m.z_m) / depth[centre]
    bottom = HEIGHT_PX / 2 + f * m.z_m / depth[centre]
    column = img[:, centre].astype(int)
    wall_rows = np.nonzero((np.abs(column - column[HEIGHT_PX // 2]).sum(axis=1)) == 0)[0]
    assert wall_rows[0] == math.ceil(top)
    assert wall_rows[-1] == math.ceil(bottom) - 1


def test_columns_are_perpendicular_depths_so_a_facing_wall_is_straight() -> None:
    r = CameraRenderer(box_world(10.0, 10.0))
    depth, *_ = r.column_depths_m(Pose2D(5.0, 5.0, 0.0), mount(1))
    assert np.allclose(depth, depth[WIDTH_PX // 2], atol=1e-6)  # no fisheye bending


def test_nearer_walls_are_brighter_and_taller() -> None:
    world = box_world(10.0, 10.0)
    r = CameraRenderer(world)
    near = r.render(Pose2D(7.0, 5.0, 0.0), 1)
    far = r.render(Pose2D(2.0, 5.0, 0.0), 1)
    c = WIDTH_PX // 2
    assert near[HEIGHT_PX // 2, c].sum() > far[HEIGHT_PX // 2, c].sum()
    wall_near = (np.abs(near[:, c].astype(int) - near[HEIGHT_PX // 2, c]).sum(axis=1) == 0).sum()
    wall_far = (np.abs(far[:, c].astype(int) - far[HEIGHT_PX // 2, c]).sum(axis=1) == 0).sum()
    assert wall_near > wall_far


def test_rendering_is_deterministic() -> None:
    world = corridor_office_world()
    pose = Pose2D(6.0, 2.0, 0.3)  # on the ramp: the horizon moves too
    a = CameraRenderer(world).render(pose, 1)
    b = CameraRenderer(world).render(pose, 1)
    assert a.shape == (HEIGHT_PX, WIDTH_PX, 3) and a.dtype == np.uint8
    assert np.array_equal(a, b)


def test_the_three_mounts_render_different_views() -> None:
    world = corridor_office_world()
    r = CameraRenderer(world)
    pose = Pose2D(4.0, 2.2, 0.0)
    imgs = [r.render(pose, n) for n in (1, 2, 3)]
    for i in range(3):
        for j in range(i + 1, 3):
            assert np.abs(imgs[i].astype(int) - imgs[j].astype(int)).mean() > 5.0
    assert [m.name for m in MOUNTS] == ["front", "rear", "mast"]


def test_ramp_pitch_moves_the_horizon() -> None:
    world = corridor_office_world()
    r = CameraRenderer(world)
    level = r.render(Pose2D(4.0, 2.2, 0.0), 1)
    on_ramp = r.render(Pose2D(6.0, 2.2, 0.0), 1)
    assert world.attitude(6.0, 2.2, 0.0)[0] != 0.0
    assert not np.array_equal(level[:, 0], on_ramp[:, 0])


def test_unknown_camera_is_refused() -> None:
    with pytest.raises(ValueError, match=r"camera must be 1\.\.3"):
        mount(4)


@given(st.integers(0, 2**40), st.integers(1, 3))
@settings(max_examples=50, deadline=None)
def test_frame_code_round_trips(stamp_ms: int, camera: int) -> None:
    img = np.full((HEIGHT_PX, WIDTH_PX, 3), 77, dtype=np.uint8)
    draw_code(img, stamp_ms, camera)
    assert read_code(img) == (stamp_ms % 2**32, camera)


def test_frame_code_golden_bits_and_noise() -> None:
    bits = code_bits(0x01020304, 2)
    assert bits[:8] == [0, 0, 0, 0, 0, 0, 0, 1] and bits[32:40] == [0, 0, 0, 0, 0, 0, 1, 0]
    assert bits[40:] == [int(b) for b in format((1 + 2 + 3 + 4 + 2) ^ 0x5A, "08b")]
    img = np.zeros((HEIGHT_PX, WIDTH_PX, 3), dtype=np.uint8)
    draw_code(img, 0x01020304, 2)
    rng = np.random.default_rng(1)
    noisy = np.clip(img.astype(int) + rng.integers(-60, 60, img.shape), 0, 255).astype(np.uint8)
    assert read_code(noisy) == (0x01020304, 2)
    img[CODE_CELL_PX // 2, CODE_CELL_PX // 2] ^= 255  # one flipped bit fails the check
    assert read_code(img) is None
