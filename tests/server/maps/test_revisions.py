"""Map revisions: rasterization, history (undo/redo/revert/restore), persistence, limits."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from server.maps.revision_shapes import (
    CellValue,
    Rect,
    RevisionError,
    Shape,
    make_rect,
    make_stroke,
    shape_from_json,
    shape_to_json,
)
from server.maps.revisions import RevisionConflict, RevisionNotFound, RevisionStore

FREE, OCC, UNK = CellValue.FREE, CellValue.OCCUPIED, CellValue.UNKNOWN


class Clock:
    def __init__(self) -> None:
        self.now_ns = 1_700_000_000_000_000_000

    def __call__(self) -> int:
        self.now_ns += 1_000_000
        return self.now_ns


def new_store(tmp_path: Path) -> tuple[RevisionStore, list[tuple[float, float, float, float]]]:
    changes: list[tuple[float, float, float, float]] = []
    store = RevisionStore(tmp_path / "revisions.json", clock=Clock(), on_change=changes.append)
    return store, changes


def unknown(h: int, w: int) -> np.ndarray:
    return np.full((h, w), -1, dtype=np.int8)


# --- rasterization: golden cells -----------------------------------------------------------


def test_rect_paints_every_overlapping_cell_and_leaves_the_input_alone(tmp_path: Path) -> None:
    store, _ = new_store(tmp_path)
    store.commit("ann", [make_rect(0.5, 0.5, 1.5, 1.2, OCC)])
    grid = unknown(3, 4)
    out = store.overlay(grid, 0.0, 0.0, 1.0)
    expected = np.array(
        [[100, 100, -1, -1], [100, 100, -1, -1], [-1, -1, -1, -1]],
        dtype=np.int8,
    )
    np.testing.assert_array_equal(out, expected)
    assert (grid == -1).all()


def test_rect_corners_in_any_order_and_row_zero_is_lowest_y(tmp_path: Path) -> None:
    store, _ = new_store(tmp_path)
    # Top-right corner first; y in [2, 3) is row 2 (the top row of a 3-row grid).
    store.commit("ann", [make_rect(4.0, 3.0, 3.0, 2.0, FREE)])
    out = store.overlay(unknown(3, 4), 0.0, 0.0, 1.0)
    assert out[2, 3] == 0
    assert (out[:2] == -1).all() and (out[2, :3] == -1).all()


def test_brush_radius_zero_still_paints_the_cell_under_each_point(tmp_path: Path) -> None:
    store, _ = new_store(tmp_path)
    store.commit("ann", [make_stroke([(0.2, 0.2), (2.9, 0.1)], 0.0, OCC)])
    out = store.overlay(unknown(2, 3), 0.0, 0.0, 1.0)
    # radius 0: only centres exactly on the segment (none) plus the two end cells.
    np.testing.assert_array_equal(out, np.array([[100, -1, 100], [-1, -1, -1]], dtype=np.int8))


def test_brush_disc_covers_cell_centres_within_radius(tmp_path: Path) -> None:
    store, _ = new_store(tmp_path)
    store.commit("ann", [make_stroke([(2.5, 2.5)], 1.0, FREE)])
    out = store.overlay(np.full((5, 5), 100, dtype=np.int8), 0.0, 0.0, 1.0)
    # a plus shape: the centre and its 4 neighbours (diagonals are sqrt(2) away)
    expected = np.full((5, 5), 100, dtype=np.int8)
    for c, r in [(2, 2), (1, 2), (3, 2), (2, 1), (2, 3)]:
        expected[r, c] = 0
    np.testing.assert_array_equal(out, expected)


def test_line_from_json_is_a_thin_stroke(tmp_path: Path) -> None:
    store, _ = new_store(tmp_path)
    line = shape_from_json({"kind": "line", "p0_m": [0.5, 0.5], "p1_m": [3.5, 3.5], "value": "unknown"})
    store.commit("ann", [line])
    out = store.overlay(np.zeros((4, 4), dtype=np.int8), 0.0, 0.0, 1.0)
    np.testing.assert_array_equal(out, np.where(np.eye(4, dtype=bool), -1, 0).astype(np.int8))


def test_later_revisions_paint_over_earlier_ones(tmp_path: Path) -> None:
    store, _ = new_store(tmp_path)
    store.commit("ann", [make_rect(0, 0, 2, 1, OCC)])
    store.commit("bob", [make_rect(1, 0, 2, 1, FREE)])
    out = store.overlay(unknown(1, 3), 0.0, 0.0, 1.0)
    np.testing.assert_array_equal(out, np.array([[100, 0, -1]], dtype=np.int8))


def test_shapes_outside_the_grid_change_nothing(tmp_path: Path) -> None:
    store, _ = new_store(tmp_path)
    store.commit("ann", [make_rect(10, 10, 12, 12, OCC), make_stroke([(-5.0, -5.0)], 1.0, OCC)])
    out = store.overlay(unknown(4, 4), 0.0, 0.0, 1.0)
    assert (out == -1).all()


# --- rasterization: properties -------------------------------------------------------------

RES = 0.25  # exact in binary, so origin shifts by whole cells are exact too
coords = st.floats(-4.0, 4.0, allow_nan=False).map(lambda v: round(v, 3))
values = st.sampled_from([FREE, OCC, UNK])
strokes = st.builds(
    lambda pts, r, v: make_stroke(pts, r, v),
    st.lists(st.tuples(coords, coords), min_size=1, max_size=5),
    st.floats(0.0, 1.0).map(lambda v: round(v, 3)),
    values,
)
rects = st.builds(make_rect, coords, coords, coords, coords, values)
shape_lists = st.lists(st.one_of(strokes, rects), min_size=1, max_size=4)


@settings(max_examples=60, deadline=None)
@given(shapes=shape_lists, grow_left=st.integers(0, 3), grow_down=st.integers(0, 3))
def test_edits_stay_put_in_the_world_when_the_grid_grows(
    tmp_path_factory: pytest.TempPathFactory, shapes: list[Shape], grow_left: int, grow_down: int
) -> None:
    store = RevisionStore(tmp_path_factory.mktemp("grow") / "r.json", clock=Clock())
    store.commit("ann", shapes)
    w, h, ox, oy = 24, 20, -3.0, -2.5
    small = store.overlay(unknown(h, w), ox, oy, RES)
    # The grown grid adds whole tiles of 8 cells on the left/bottom, moving its origin.
    dx, dy = 8 * grow_left, 8 * grow_down
    big = store.overlay(unknown(h + dy + 8, w + dx + 8), ox - dx * RES, oy - dy * RES, RES)
    np.testing.assert_array_equal(big[dy : dy + h, dx : dx + w], small)


@settings(max_examples=60, deadline=None)
@given(shapes=shape_lists, col0=st.integers(0, 16), row0=st.integers(0, 12))
def test_overlay_region_equals_the_same_window_of_the_whole_overlay(
    tmp_path_factory: pytest.TempPathFactory, shapes: list[Shape], col0: int, row0: int
) -> None:
    store = RevisionStore(tmp_path_factory.mktemp("tile") / "r.json", clock=Clock())
    store.commit("ann", shapes)
    rng = np.random.default_rng(col0 * 100 + row0)
    grid = rng.integers(-1, 101, size=(20, 24)).astype(np.int8)
    whole = store.overlay(grid, -3.0, -2.5, RES)
    tile = grid[row0 : row0 + 8, col0 : col0 + 8]
    part = store.overlay_region(tile, col0, row0, -3.0, -2.5, RES)
    np.testing.assert_array_equal(part, whole[row0 : row0 + 8, col0 : col0 + 8])


@given(shape=st.one_of(strokes, rects))
def test_shape_json_round_trip(shape: Shape) -> None:
    assert shape_from_json(json.loads(json.dumps(shape_to_json(shape)))) == shape


# --- history ------------------------------------------------------------------------------


def test_undo_redo_and_version(tmp_path: Path) -> None:
    store, changes = new_store(tmp_path)
    a = store.commit("ann", [make_rect(0, 0, 1, 1, OCC)])
    b = store.commit("ann", [make_rect(1, 0, 2, 1, OCC)])
    assert store.version == 2 and store.can_undo and not store.can_redo
    assert store.undo("ann").id == b.id
    out = store.overlay(unknown(1, 2), 0.0, 0.0, 1.0)
    np.testing.assert_array_equal(out, np.array([[100, -1]], dtype=np.int8))
    assert store.redo("ann").id == b.id
    assert store.undo("ann").id == b.id
    assert store.undo("ann").id == a.id
    with pytest.raises(RevisionConflict, match="nothing to undo"):
        store.undo("ann")
    assert (store.overlay(unknown(1, 2), 0.0, 0.0, 1.0) == -1).all()
    assert store.version == 6
    assert changes[0] == (0.0, 0.0, 1.0, 1.0) and changes[1] == (1.0, 0.0, 2.0, 1.0)
    assert len(changes) == 6


def test_a_new_commit_clears_redo(tmp_path: Path) -> None:
    store, _ = new_store(tmp_path)
    store.commit("ann", [make_rect(0, 0, 1, 1, OCC)])
    store.undo("ann")
    store.commit("ann", [make_rect(1, 0, 2, 1, OCC)])
    with pytest.raises(RevisionConflict, match="nothing to redo"):
        store.redo("ann")


def test_revert_and_restore_from_the_history_list(tmp_path: Path) -> None:
    store, _ = new_store(tmp_path)
    a = store.commit("ann", [make_rect(0, 0, 1, 1, OCC)])
    store.commit("bob", [make_rect(1, 0, 2, 1, FREE)])
    reverted = store.revert(a.id, "bob")
    assert not reverted.active and reverted.reverted_by == "bob" and reverted.reverted_ns is not None
    out = store.overlay(unknown(1, 2), 0.0, 0.0, 1.0)
    np.testing.assert_array_equal(out, np.array([[-1, 0]], dtype=np.int8))
    with pytest.raises(RevisionConflict, match="already reverted"):
        store.revert(a.id, "bob")
    with pytest.raises(RevisionNotFound):
        store.revert(99, "bob")
    store.restore(a.id, "ann")
    assert store.get(a.id).active
    # undo skips nothing that is still active: the newest commit goes first
    assert store.undo("ann").author == "bob"


def test_undo_skips_a_revision_reverted_from_the_list(tmp_path: Path) -> None:
    store, _ = new_store(tmp_path)
    a = store.commit("ann", [make_rect(0, 0, 1, 1, OCC)])
    b = store.commit("ann", [make_rect(1, 0, 2, 1, OCC)])
    store.revert(b.id, "ann")
    assert store.undo("ann").id == a.id


# --- persistence --------------------------------------------------------------------------


def test_history_survives_a_restart(tmp_path: Path) -> None:
    store, _ = new_store(tmp_path)
    store.commit("ann", [make_stroke([(0.5, 0.5), (1.5, 0.5)], 0.1, OCC)], note="door")
    b = store.commit("bob", [make_rect(0, 1, 1, 2, FREE)])
    store.undo("bob")
    grid = unknown(2, 2)
    before = store.overlay(grid, 0.0, 0.0, 1.0)
    again = RevisionStore(tmp_path / "revisions.json", clock=Clock())
    assert again.revisions() == store.revisions()
    assert again.version == store.version and again.load_error is None
    np.testing.assert_array_equal(again.overlay(grid, 0.0, 0.0, 1.0), before)
    assert again.redo("bob").id == b.id
    assert not list(tmp_path.glob("*.tmp"))


def test_a_corrupt_file_is_moved_aside_not_lost(tmp_path: Path) -> None:
    path = tmp_path / "revisions.json"
    path.write_text('{"format": 1, "revisions": [{"id": "x"')
    store = RevisionStore(path, clock=Clock())
    assert store.revisions() == () and store.load_error is not None
    aside = list(tmp_path.glob("revisions.json.corrupt-*"))
    assert len(aside) == 1 and aside[0].read_text().startswith('{"format": 1')
    store.commit("ann", [make_rect(0, 0, 1, 1, OCC)])
    assert aside[0].exists() and json.loads(path.read_text())["revisions"][0]["author"] == "ann"


def test_one_bad_revision_is_set_aside_and_the_good_ones_kept(tmp_path: Path) -> None:
    path = tmp_path / "revisions.json"
    store = RevisionStore(path, clock=Clock())
    a = store.commit("ann", [make_rect(0, 0, 1, 1, OCC)])
    b = store.commit("bob", [make_rect(2, 2, 3, 3, FREE)])
    c = store.commit("cy", [make_rect(4, 4, 5, 5, OCC)])
    doc = json.loads(path.read_text())
    doc["revisions"][1]["shapes"][0]["x1_m"] = "not a number"  # b goes bad on disk
    path.write_text(json.dumps(doc))
    again = RevisionStore(path, clock=Clock())
    assert [r.id for r in again.revisions()] == [a.id, c.id]
    assert again.load_error is not None and "1 unreadable revision" in again.load_error
    aside = list(tmp_path.glob("revisions.json.bad-*"))
    assert len(aside) == 1
    kept = json.loads(aside[0].read_text())["bad"]
    assert [e["entry"]["id"] for e in kept] == [b.id] and "number" in kept[0]["error"]
    assert not list(tmp_path.glob("revisions.json.corrupt-*"))
    # the file now holds the good ones only, so the next start is clean
    third = RevisionStore(path, clock=Clock())
    assert [r.id for r in third.revisions()] == [a.id, c.id] and third.load_error is None
    assert third.undo("ann").id == c.id


# --- limits -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("shape", "reason"),
    [
        ({"kind": "rect", "x0_m": 0, "y0_m": 0, "x1_m": math.nan, "y1_m": 1, "value": "free"}, "finite"),
        ({"kind": "rect", "x0_m": 0, "y0_m": 0, "x1_m": 500, "y1_m": 1, "value": "free"}, "larger"),
        ({"kind": "rect", "x0_m": True, "y0_m": 0, "x1_m": 1, "y1_m": 1, "value": "free"}, "number"),
        ({"kind": "brush", "points_m": [[0, 0]], "radius_m": 9, "value": "free"}, "radius_m"),
        ({"kind": "brush", "points_m": [], "radius_m": 1, "value": "free"}, "points"),
        ({"kind": "brush", "points_m": [[0, 0, 0]], "radius_m": 1, "value": "free"}, "point 0"),
        ({"kind": "brush", "points_m": [[0, 0]] * 5000, "radius_m": 1, "value": "free"}, "points"),
        ({"kind": "line", "p0_m": [0, 0], "p1_m": [1, 1], "width_m": "x", "value": "free"}, "width_m"),
        ({"kind": "blob", "value": "free"}, "kind"),
        ({"kind": "rect", "x0_m": 0, "y0_m": 0, "x1_m": 1, "y1_m": 1, "value": "grey"}, "value"),
        ([1, 2], "object"),
    ],
)
def test_bad_shapes_are_refused_with_a_reason(shape: object, reason: str) -> None:
    with pytest.raises(RevisionError, match=reason):
        shape_from_json(shape)


def test_bad_revisions_are_refused_and_change_nothing(tmp_path: Path) -> None:
    store, changes = new_store(tmp_path)
    with pytest.raises(RevisionError, match="shapes"):
        store.commit("ann", [])
    with pytest.raises(RevisionError, match="author"):
        store.commit("  ", [Rect(0, 0, 1, 1, OCC)])
    with pytest.raises(RevisionError, match="note"):
        store.commit("ann", [Rect(0, 0, 1, 1, OCC)], note="x" * 201)
    assert store.version == 0 and not changes and not (tmp_path / "revisions.json").exists()


def test_the_history_has_a_total_size_limit(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import server.maps.revisions as revisions

    monkeypatch.setattr(revisions, "MAX_TOTAL_POINTS", 10)
    store, _ = new_store(tmp_path)
    store.commit("ann", [make_stroke([(0.0, 0.0)] * 8, 0.1, OCC)])
    with pytest.raises(RevisionConflict, match="10 points"):
        store.commit("ann", [make_rect(0, 0, 1, 1, OCC), make_rect(0, 0, 1, 1, OCC)])
    store.commit("ann", [make_rect(0, 0, 1, 1, OCC)])  # exactly at the limit
    # the count survives a restart
    again = RevisionStore(tmp_path / "revisions.json", clock=Clock())
    with pytest.raises(RevisionConflict):
        again.commit("ann", [make_stroke([(0.0, 0.0)], 0.1, OCC)])


def test_the_file_is_the_whole_history_as_json_after_every_kind_of_change(tmp_path: Path) -> None:
    """The file is joined from each revision's cached text; it must be exactly what encoding
    the whole history at once gives, after commits, undo, redo, revert and restore."""
    from server.maps.revisions import FILE_FORMAT, revision_to_json

    path = tmp_path / "revisions.json"
    store = RevisionStore(path)
    brush = shape_from_json(
        {"kind": "brush", "points_m": [[0, 0], [1, 0.5]], "radius_m": 0.2, "value": "free"}
    )
    rect = shape_from_json(
        {"kind": "rect", "x0_m": -1, "y0_m": -1, "x1_m": 1, "y1_m": 1, "value": "occupied"}
    )
    steps = [
        lambda: store.commit("ada", [brush], "first"),
        lambda: store.commit("bob", [rect, brush], 'quote " and ünïcode'),
        lambda: store.undo("ada"),
        lambda: store.redo("ada"),
        lambda: store.revert(1, "bob"),
        lambda: store.commit("ada", [rect]),
        lambda: store.restore(1, "ada"),
    ]
    for step in steps:
        step()
        whole = {
            "format": FILE_FORMAT,
            "version": store.version,
            "undo": store._undo,
            "redo": store._redo,
            "revisions": [revision_to_json(r) for r in store.revisions()],
        }
        assert path.read_text(encoding="utf-8") == json.dumps(whole, separators=(",", ":"))
    again = RevisionStore(path)
    assert again.revisions() == store.revisions() and again.version == store.version


# --- keep-out zones: a value of their own, on a layer of their own -------------------------

KEEPOUT = CellValue.KEEPOUT


def test_keepout_is_a_layer_of_its_own_never_the_map(tmp_path: Path) -> None:
    store, changes = new_store(tmp_path)
    geometry = (0.0, 0.0, 1.0, 4, 3)
    assert store.keepout_cells(geometry) is None
    ko = store.commit("ann", [make_rect(1.2, 0.2, 2.8, 0.8, KEEPOUT)], note="bay")
    store.commit("bob", [make_rect(0.1, 2.1, 0.9, 2.9, OCC)])
    mask = store.keepout_cells(geometry)
    assert mask is not None and mask.dtype == np.bool_
    assert sorted(zip(*np.nonzero(mask), strict=True)) == [(0, 1), (0, 2)]
    # The map overlay holds the occupied edit only: a keep-out never becomes an occupancy.
    out = store.overlay(unknown(3, 4), 0.0, 0.0, 1.0)
    expected = unknown(3, 4)
    expected[2, 0] = 100
    np.testing.assert_array_equal(out, expected)
    layer = store.layer_cells(geometry)
    assert layer is not None and not (layer == np.int8(KEEPOUT)).any()
    assert changes[0] == ko.bounds()


def test_keepout_undo_redo_revert_and_restart(tmp_path: Path) -> None:
    store, _ = new_store(tmp_path)
    geometry = (-1.0, -1.0, 0.5, 8, 8)
    a = store.commit("ann", [make_stroke([(0.25, 0.25)], 0.0, KEEPOUT)])
    store.commit("ann", [make_rect(-0.9, -0.9, -0.6, -0.6, KEEPOUT)])
    both = store.keepout_cells(geometry)
    assert both is not None and int(both.sum()) == 2
    store.undo("ann")
    one = store.keepout_cells(geometry)
    assert one is not None and sorted(zip(*np.nonzero(one), strict=True)) == [(2, 2)]
    store.redo("ann")
    store.revert(a.id, "bob")
    left = store.keepout_cells(geometry)
    assert left is not None and sorted(zip(*np.nonzero(left), strict=True)) == [(0, 0)]
    store.restore(a.id, "bob")
    stored = json.loads((tmp_path / "revisions.json").read_text())
    assert [s["value"] for r in stored["revisions"] for s in r["shapes"]] == ["keep-out", "keep-out"]
    again = RevisionStore(tmp_path / "revisions.json", clock=Clock())  # a restart
    assert again.revisions() == store.revisions() and again.load_error is None
    np.testing.assert_array_equal(again.keepout_cells(geometry), both)
    # A grown grid (origin moved by whole cells) keeps them where they are in the world.
    grown = again.keepout_cells((-2.0, -1.0, 0.5, 10, 8))
    assert grown is not None and sorted(zip(*np.nonzero(grown), strict=True)) == [(0, 2), (2, 4)]
    store.revert(a.id, "bob")
    store.undo("ann")
    assert store.keepout_cells(geometry) is None


def test_keepout_value_round_trips_through_json() -> None:
    shape = {"kind": "line", "p0_m": [0, 0], "p1_m": [1, 0], "width_m": 0.4, "value": "keep-out"}
    parsed = shape_from_json(shape)
    assert parsed.value is KEEPOUT
    assert shape_to_json(parsed) == {
        "kind": "brush",
        "points_m": [[0.0, 0.0], [1.0, 0.0]],
        "radius_m": 0.2,
        "value": "keep-out",
    }
    with pytest.raises(RevisionError, match="keep-out"):
        shape_from_json({**shape, "value": "keepout"})
    with pytest.raises(RevisionError, match="value"):
        shape_from_json({**shape, "value": 101})
