"""The map colours the 2D console map and the 3D view share (the browser side is checked
against these in ``tests/web/test_console_js.py``)."""

from __future__ import annotations

import numpy as np
import pytest

from server.maps.palette import EDIT_TINT, cell_rgb


def test_trinary_shades_flipped_rows_and_half_tinted_edits() -> None:
    occ = np.array([[0, 100, -1], [20, 21, 65]], dtype=np.int8)  # row 0 = lowest y
    edited = np.array([[False, True, False], [True, False, False]])
    plain = cell_rgb(occ)
    assert plain[:, :, 0].tolist() == [[254, 205, 0], [254, 0, 205]]  # image order: top = highest y
    assert (plain[:, :, 0] == plain[:, :, 1]).all() and (plain[:, :, 1] == plain[:, :, 2]).all()
    marked = cell_rgb(occ, edited)
    assert marked[0, 0].tolist() == [(254 + 255) // 2, (254 + 140) // 2, (254 + 0) // 2]  # edited free
    assert marked[1, 1].tolist() == [255 // 2, 140 // 2, 0]  # edited occupied
    assert marked[0, 1].tolist() == [205, 205, 205] and marked[1, 0].tolist() == [254, 254, 254]
    assert EDIT_TINT == (255, 140, 0)


def test_a_mask_of_another_shape_is_refused() -> None:
    with pytest.raises(ValueError, match="does not match"):
        cell_rgb(np.zeros((2, 3), dtype=np.int8), np.zeros((3, 2), dtype=bool))
