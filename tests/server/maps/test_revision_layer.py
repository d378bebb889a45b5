"""The revision layer: rasterised once, kept equal to a full redraw through every change."""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from server.maps.revision_layer import NO_EDIT, composite
from server.maps.revision_shapes import (
    CellValue,
    PaintList,
    Selection,
    make_rect,
    make_stroke,
    paint_cost_m2,
)
from server.maps.revisions import MAX_REVISION_COST_M2, RevisionError, RevisionStore

RES = 0.1
GEOM = (-3.0, -2.0, RES, 80, 60)


def full_redraw(
    store: RevisionStore, geom: tuple[float, float, float, int, int], select: Selection = Selection.MAP
) -> np.ndarray:
    ox, oy, res, w, h = geom
    out = np.full((h, w), NO_EDIT, dtype=np.int8)
    PaintList(store.revisions(), select).paint(out, ox, oy, res)
    return out


coord = st.floats(-4.0, 6.0)
value = st.sampled_from([CellValue.FREE, CellValue.OCCUPIED, CellValue.UNKNOWN, CellValue.KEEPOUT])
shape = st.one_of(
    st.builds(
        lambda pts, r, v: make_stroke(pts, r, v),
        st.lists(st.tuples(coord, coord), min_size=1, max_size=6),
        st.floats(0.0, 0.6),
        value,
    ),
    st.builds(lambda a, b, c, d, v: make_rect(a, b, c, d, v), coord, coord, coord, coord, value),
)
step = st.one_of(
    st.tuples(st.just("commit"), st.lists(shape, min_size=1, max_size=3)),
    st.tuples(st.sampled_from(["undo", "redo"]), st.none()),
    st.tuples(st.sampled_from(["revert", "restore"]), st.integers(1, 6)),
)


@settings(max_examples=25, deadline=None)
@given(steps=st.lists(step, min_size=1, max_size=10))
def test_incremental_layer_equals_a_full_redraw(steps: list[tuple[str, object]]) -> None:
    with tempfile.TemporaryDirectory() as d:
        store = RevisionStore(Path(d) / "r.json")
        store.commit("a", [make_rect(0, 0, 0.5, 0.5, CellValue.OCCUPIED)])
        store.commit("a", [make_rect(1, 1, 1.5, 1.5, CellValue.KEEPOUT)])
        assert store.layer_cells(GEOM) is not None  # the layers exist from here on
        assert store.keepout_cells(GEOM) is not None
        rebuilds, keepout_rebuilds = store.layer.rebuilds, store.keepout.rebuilds
        for kind, arg in steps:
            try:
                if kind == "commit":
                    store.commit("a", arg)  # type: ignore[arg-type]
                elif kind in ("undo", "redo"):
                    getattr(store, kind)("a")
                else:
                    getattr(store, kind)(arg, "a")
            except RevisionError:
                continue
        layer = store.layer_cells(GEOM)
        want = full_redraw(store, GEOM)
        assert not (want == np.int8(CellValue.KEEPOUT)).any()  # keep-outs never reach the map
        if layer is None:
            assert (want == NO_EDIT).all()
        else:
            assert np.array_equal(layer, want)
            assert store.layer.rebuilds == rebuilds  # incremental: never redrawn in full
        keepout = store.keepout_cells(GEOM)
        want_ko = full_redraw(store, GEOM, Selection.KEEPOUT) == np.int8(CellValue.KEEPOUT)
        if keepout is None:
            assert not want_ko.any()
        else:
            assert np.array_equal(keepout, want_ko)
            assert store.keepout.rebuilds == keepout_rebuilds


def test_a_grown_grid_shifts_the_layer_without_a_redraw(tmp_path: Path) -> None:
    store = RevisionStore(tmp_path / "r.json")
    store.commit("a", [make_stroke([(0.0, 0.0), (1.0, 0.5)], 0.3, CellValue.FREE)])
    store.layer_cells(GEOM)
    grown = (GEOM[0] - 64 * RES, GEOM[1], RES, GEOM[3] + 64, GEOM[4] + 64)
    layer = store.layer_cells(grown)
    assert layer is not None and store.layer.rebuilds == 1
    assert np.array_equal(layer, full_redraw(store, grown))
    other = (0.05, 0.0, RES, 30, 30)  # not aligned with the old cells: a rebuild
    assert np.array_equal(store.layer_cells(other), full_redraw(store, other))  # type: ignore[arg-type]
    assert store.layer.rebuilds == 2


def test_composite_applies_only_edited_cells() -> None:
    occ = np.array([[10, 20], [-1, 100]], dtype=np.int8)
    layer = np.array([[NO_EDIT, 0], [100, NO_EDIT]], dtype=np.int8)
    assert composite(occ, layer).tolist() == [[10, 0], [100, 100]]


def test_the_heavy_brush_of_the_attack_is_refused_and_costs_nothing(tmp_path: Path) -> None:
    store = RevisionStore(tmp_path / "r.json")
    pts = [(i * 0.1, (i % 2) * 0.1) for i in range(1024)]
    heavy = make_stroke(pts, 5.0, CellValue.OCCUPIED)
    assert paint_cost_m2(heavy) > MAX_REVISION_COST_M2
    with pytest.raises(RevisionError, match="paints"):
        store.commit("a", [heavy])
    assert store.revisions() == () and not (tmp_path / "r.json").exists()
    # the same stroke with a 1 m brush is accepted
    store.commit("a", [make_stroke(pts, 1.0, CellValue.OCCUPIED)])
    assert len(store.revisions()) == 1
