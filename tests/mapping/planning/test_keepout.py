"""Keep-out masks: painting, resampling and the nav2 keepout-mask PGM+YAML round trip."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from mapping.grid import OccupancyGrid
from mapping.map_codec import decode_pgm
from mapping.mapfiles import MapFileError
from mapping.planning.keepout import KeepoutMask


@settings(max_examples=25, deadline=None)
@given(mask=arrays(np.bool_, st.tuples(st.integers(1, 30), st.integers(1, 30))))
def test_bytes_round_trip_keeps_every_cell(mask: np.ndarray) -> None:
    km = KeepoutMask(mask, 0.05, -1.25, 3.5)
    pgm, yml = km.pgm_yaml_bytes()
    back = KeepoutMask.from_bytes(pgm, yml)
    assert np.array_equal(back.mask, mask)
    assert (back.resolution_m, back.origin_x_m, back.origin_y_m) == (0.05, -1.25, 3.5)


def test_file_is_a_nav2_keepout_mask(tmp_path: Path) -> None:
    mask = np.zeros((3, 4), dtype=bool)
    mask[0, 0] = True  # lowest row, first column -> bottom-left pixel of the image
    km = KeepoutMask(mask, 0.1, 0.0, 0.0)
    km.save(tmp_path / "keepout.pgm")
    meta = yaml.safe_load((tmp_path / "keepout.yaml").read_text())
    assert meta["image"] == "keepout.pgm"
    assert meta["mode"] == "trinary" and meta["negate"] == 0
    px, _ = decode_pgm((tmp_path / "keepout.pgm").read_bytes(), 10_000, "keepout")
    # Keep-out is black (occupied, lethal in nav2's filter); everything else white (free).
    expected = np.full((3, 4), 254, dtype=np.uint8)
    expected[2, 0] = 0
    assert np.array_equal(px, expected)
    back = KeepoutMask.load(tmp_path / "keepout.yaml")
    assert np.array_equal(back.mask, mask)


def test_a_corrupt_mask_file_is_a_clear_error(tmp_path: Path) -> None:
    (tmp_path / "k.yaml").write_text(
        "image: k.pgm\nresolution: 0.1\norigin: [0, 0, 0]\n"
        "negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    (tmp_path / "k.pgm").write_bytes(b"P5\n4 4\n255\n\x00")
    with pytest.raises(MapFileError, match=r"k\.pgm"):
        KeepoutMask.load(tmp_path / "k.yaml")


def test_paint_rect_uses_cell_centres_and_clears() -> None:
    km = KeepoutMask(np.zeros((10, 10), dtype=bool), 0.1, 0.0, 0.0)
    # Corners in any order; centres 0.15 and 0.25 lie in x 0.06..0.3, 0.05 and 0.15 in y 0..0.2.
    assert km.paint_rect(0.3, 0.2, 0.06, 0.0) == 4
    assert km.mask[0:2, 1:3].all() and km.mask.sum() == 4
    assert km.paint_rect(5.0, 5.0, 6.0, 6.0) == 0  # off the mask
    km.paint_rect(0.0, 0.0, 1.0, 1.0, keep_out=False)
    assert not km.mask.any()


def test_on_grid_samples_by_world_position() -> None:
    mask = np.zeros((2, 2), dtype=bool)
    mask[1, 0] = True  # x in [0, 1), y in [1, 2)
    km = KeepoutMask(mask, 1.0, 0.0, 0.0)
    out = km.on_grid(0.5, -0.5, 0.0, 6, 5)  # x from -0.5, y from 0, 0.5 m cells
    expected = np.zeros((5, 6), dtype=bool)
    expected[2:4, 1:3] = True
    assert np.array_equal(out, expected)


def test_empty_like_matches_the_grid() -> None:
    grid = OccupancyGrid.from_occupancy(np.zeros((4, 7), dtype=np.int8), 0.2, 1.0, 2.0)
    km = KeepoutMask.empty_like(grid)
    assert km.mask.shape == (4, 7) and not km.mask.any()
    assert (km.resolution_m, km.origin_x_m, km.origin_y_m) == (0.2, 1.0, 2.0)


def test_bad_masks_are_refused() -> None:
    with pytest.raises(ValueError, match="2-D"):
        KeepoutMask(np.zeros(3, dtype=bool), 0.1, 0, 0)
    with pytest.raises(ValueError, match="resolution_m"):
        KeepoutMask(np.zeros((2, 2), dtype=bool), 0.0, 0, 0)
