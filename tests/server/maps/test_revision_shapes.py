"""``server/maps/revision_shapes.py``: a stroke's arrays, built once, paint what its points say."""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from server.maps.revision_kernel import paint_segments
from server.maps.revision_shapes import CellValue, PaintList, Shape, Stroke

coord = st.floats(-3.0, 9.0, allow_nan=False)


@settings(max_examples=100, deadline=None)
@given(pts=st.lists(st.tuples(coord, coord), min_size=1, max_size=12), r=st.floats(0.0, 2.5, allow_nan=False))
def test_the_arrays_and_bounds_are_the_tuples_own(pts: list[tuple[float, float]], r: float) -> None:
    s = Stroke(tuple(pts), r, CellValue.OCCUPIED)
    pairs = list(itertools.pairwise(pts)) or [(pts[0], pts[0])]
    assert s.segments.tolist() == [[a[0], a[1], b[0], b[1]] for a, b in pairs]
    assert s.points_array.tolist() == [list(p) for p in pts]
    xs, ys = [p[0] for p in pts], [p[1] for p in pts]
    assert s.bounds() == (min(xs) - r, min(ys) - r, max(xs) + r, max(ys) + r)
    with pytest.raises(ValueError):
        s.segments[0, 0] = 1.0  # shared by every paint: read-only


def test_the_arrays_take_no_part_in_equality_or_hash() -> None:
    a = Stroke(((0.0, 0.0), (1.0, 1.0)), 0.2, CellValue.FREE)
    b = Stroke(((0.0, 0.0), (1.0, 1.0)), 0.2, CellValue.FREE)
    assert a == b and hash(a) == hash(b)
    assert a != Stroke(((0.0, 0.0), (1.0, 2.0)), 0.2, CellValue.FREE)


@settings(max_examples=100, deadline=None)
@given(
    pts=st.lists(st.tuples(coord, coord), min_size=1, max_size=12),
    r=st.floats(0.0, 0.3, allow_nan=False),
    res=st.sampled_from([0.05, 0.1, 0.25]),
    col0=st.integers(-5, 20),
    row0=st.integers(-5, 20),
)
def test_a_window_gets_the_segments_and_the_cell_under_every_point(
    pts: list[tuple[float, float]], r: float, res: float, col0: int, row0: int
) -> None:
    s = Stroke(tuple(pts), r, CellValue.OCCUPIED)
    got = np.full((30, 40), -2, np.int8)
    PaintList([_Layer((s,))]).paint(got, -1.0, -2.0, res, col0, row0)
    expected = np.full((30, 40), -2, np.int8)
    paint_segments(expected, s.segments, r, -1.0, -2.0, res, col0, row0, 100)
    for x, y in pts:  # the reference: one point at a time, as math.floor decides
        col, row = math.floor((x + 1.0) / res) - col0, math.floor((y + 2.0) / res) - row0
        if 0 <= col < 40 and 0 <= row < 30:
            expected[row, col] = 100
    assert np.array_equal(got, expected)


@dataclasses.dataclass(frozen=True)
class _Layer:
    shapes: tuple[Shape, ...]
    active: bool = True
