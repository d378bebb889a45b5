"""The compiled brush loop paints exactly the cells the per-segment numpy form painted."""

from __future__ import annotations

import itertools
import math

import numpy as np
import numpy.typing as npt
from hypothesis import given, settings
from hypothesis import strategies as st

from server.maps.revision_kernel import paint_segments


def numpy_form(
    out: npt.NDArray[np.int8],
    seg: npt.NDArray[np.float64],
    r: float,
    ox: float,
    oy: float,
    res: float,
    value: int,
) -> None:
    """The numpy rasterisation the kernel replaced (the oracle), for a window at cell (0, 0)."""
    h, w = out.shape
    for ax, ay, bx, by in seg:
        c0 = max(0, math.floor((min(ax, bx) - r - ox) / res))
        r0 = max(0, math.floor((min(ay, by) - r - oy) / res))
        c1 = min(w, math.floor((max(ax, bx) + r - ox) / res) + 1)
        r1 = min(h, math.floor((max(ay, by) + r - oy) / res) + 1)
        if c0 >= c1 or r0 >= r1:
            continue
        cx = (ox + (np.arange(c0, c1, dtype=np.float64) + 0.5) * res)[np.newaxis, :]
        cy = (oy + (np.arange(r0, r1, dtype=np.float64) + 0.5) * res)[:, np.newaxis]
        dx, dy = bx - ax, by - ay
        len2 = dx * dx + dy * dy
        if len2 > 0.0:
            t = np.clip(((cx - ax) * dx + (cy - ay) * dy) / len2, 0.0, 1.0)
            mask = (cx - (ax + t * dx)) ** 2 + (cy - (ay + t * dy)) ** 2 <= r * r
        else:
            mask = (cx - ax) ** 2 + (cy - ay) ** 2 <= r * r
        out[r0:r1, c0:c1][mask] = value


coord = st.floats(-3.0, 9.0, allow_nan=False)


@settings(max_examples=150, deadline=None)
@given(
    pts=st.lists(st.tuples(coord, coord), min_size=1, max_size=12),
    r=st.floats(0.0, 2.5, allow_nan=False),
    res=st.sampled_from([0.05, 0.1, 0.2, 0.25]),
)
def test_the_kernel_paints_the_cells_the_numpy_form_painted(
    pts: list[tuple[float, float]], r: float, res: float
) -> None:
    pairs = list(itertools.pairwise(pts)) or [(pts[0], pts[0])]
    seg = np.array([(a[0], a[1], b[0], b[1]) for a, b in pairs], dtype=np.float64)
    expected = np.zeros((40, 50), np.int8)
    numpy_form(expected, seg, r, -1.0, -0.5, res, 100)
    got = np.zeros((40, 50), np.int8)
    paint_segments(got, seg, r, -1.0, -0.5, res, 0, 0, 100)
    assert np.array_equal(got, expected)


def test_a_window_offset_paints_the_same_cells_shifted() -> None:
    seg = np.array([[0.0, 0.0, 2.0, 1.0]])
    whole = np.zeros((30, 30), np.int8)
    paint_segments(whole, seg, 0.3, -1.0, -1.0, 0.1, 0, 0, -1)
    assert (whole == -1).sum() > 0
    part = np.zeros((10, 12), np.int8)
    paint_segments(part, seg, 0.3, -1.0, -1.0, 0.1, 8, 6, -1)  # the window's first cell is (col 8, row 6)
    assert np.array_equal(part, whole[6:16, 8:20])
