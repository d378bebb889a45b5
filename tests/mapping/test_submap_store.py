"""Submaps as arrays: exact round trips (real stores and random ones), refused damage, and a
restored store that composes exactly as the original."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mapping import compose, submap_store
from mapping.errors import MapFileError
from mapping.grid import GridConfig
from mapping.submap_store import SubmapRecord, SubmapsState
from mapping.submaps import BASE_KEY
from mapping.types import Pose2D
from tests.mapping.test_compose import BIG, CFG, drifted_run


def test_a_real_store_round_trips_and_composes_as_the_original() -> None:
    live, store, truth = drifted_run()
    store.set_base(live)  # a base layer too (key (-1, -1))
    state = submap_store.snapshot(store)
    assert store.active is not None and len(state.records) == len(store.submaps)
    back = submap_store.from_arrays(submap_store.to_arrays(state))
    assert back.equals(state)
    restored = submap_store.restore(back, CFG, store.config)
    assert restored.active is None and list(restored.submaps) == list(store.submaps)
    assert BASE_KEY in restored.submaps
    assert submap_store.snapshot(restored).equals(state)
    # Move every submap the same way in both stores: the compositions are the same cells.
    for s in (store, restored):
        s.update_poses(0, np.array([[p.x_m + 0.1, p.y_m, p.theta_rad] for p in truth]))
    a, b = live.copy(), live.copy()
    compose.apply(compose.run(compose.prepare(store, a, force=True), a), a, [])  # type: ignore[arg-type]
    compose.apply(compose.run(compose.prepare(restored, b, force=True), b), b, [])  # type: ignore[arg-type]
    np.testing.assert_array_equal(a.logodds, b.logodds)
    np.testing.assert_array_equal(a.known_mask(), b.known_mask())


def test_a_store_of_another_resolution_is_refused() -> None:
    _, store, _ = drifted_run()
    state = submap_store.snapshot(store)
    with pytest.raises(MapFileError, match="resolution"):
        submap_store.restore(state, GridConfig(resolution_m=0.1))


finite = st.floats(-1e4, 1e4, allow_nan=False)


@st.composite
def records(draw: st.DrawFn, key: tuple[int, int]) -> SubmapRecord:
    h, w = draw(st.integers(1, 5)), draw(st.integers(1, 5))
    lo = np.array(draw(st.lists(st.floats(-20, 20, width=32), min_size=h * w, max_size=h * w)), np.float32)
    known = np.array(draw(st.lists(st.booleans(), min_size=h * w, max_size=h * w)), np.bool_)
    return SubmapRecord(
        key,
        Pose2D(draw(finite), draw(finite), draw(st.floats(-3.2, 3.2))),
        Pose2D(draw(finite), draw(finite), draw(st.floats(-3.2, 3.2))),
        lo.reshape(h, w),
        known.reshape(h, w),
        draw(finite),
        draw(finite),
        draw(st.integers(0, 10**6)),
    )


@st.composite
def states(draw: st.DrawFn) -> SubmapsState:
    keys = draw(st.lists(st.tuples(st.integers(-1, 5), st.integers(-1, 500)), unique=True, max_size=6))
    return SubmapsState(
        draw(st.floats(0.01, 1.0)), draw(st.floats(0.0, 60.0)), tuple(draw(records(k)) for k in keys)
    )


@settings(max_examples=60, deadline=None)
@given(states())
def test_any_state_round_trips_through_arrays(state: SubmapsState) -> None:
    assert submap_store.from_arrays(submap_store.to_arrays(state)).equals(state)


@settings(max_examples=80, deadline=None)
@given(states(), st.data())
def test_a_damaged_array_is_refused_with_a_reason(state: SubmapsState, data: st.DataObject) -> None:
    arrays = submap_store.to_arrays(state)
    name = data.draw(st.sampled_from(sorted(arrays)))
    damage = data.draw(st.sampled_from(["drop", "dtype", "shape", "nan"]))
    a = arrays[name]
    if name.endswith("meta"):
        arrays[name] = np.array(data.draw(st.sampled_from(['{"count": 1}', "[", '{"resolution_m": -1}'])))
    elif damage == "drop":
        del arrays[name]
    elif damage == "dtype":
        arrays[name] = a.astype(np.float64 if a.dtype != np.float64 else np.int64)
    elif damage == "shape":
        arrays[name] = np.zeros((a.shape[0] + 1, *a.shape[1:]), dtype=a.dtype)
    else:
        if a.dtype.kind != "f" or a.size == 0:
            return
        b = a.copy()
        b.reshape(-1)[-1] = np.inf
        arrays[name] = b
    with pytest.raises(MapFileError, match="submaps"):
        submap_store.from_arrays(arrays)


def test_duplicate_keys_and_oversized_stores_are_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    rec = SubmapRecord((0, 1), Pose2D(0, 0, 0), Pose2D(0, 0, 0), np.zeros((2, 2), np.float32),
                       np.zeros((2, 2), np.bool_), 0.0, 0.0, 1)  # fmt: skip
    arrays = submap_store.to_arrays(SubmapsState(0.05, 1.0, (rec, rec)))
    with pytest.raises(MapFileError, match="twice"):
        submap_store.from_arrays(arrays)
    monkeypatch.setattr(submap_store, "MAX_SUBMAP_CELLS", 100)
    big = np.zeros((11, 10), np.float32)
    rec2 = SubmapRecord((0, 2), rec.pose, rec.pose, big, np.zeros(big.shape, np.bool_), 0.0, 0.0, 1)
    with pytest.raises(MapFileError, match="cells"):
        submap_store.from_arrays(submap_store.to_arrays(SubmapsState(0.05, 1.0, (rec2,))))


def test_lattice_frames_round_trip_and_a_table_without_them_reads_as_node_frames() -> None:
    # Submaps integrated with the live grid (one walk) keep their cells in a frame that is
    # not the node's: a restored store must place them as the original does after a closure.
    _, store, truth = drifted_run(True, BIG)
    assert any(s.frame_in_node != Pose2D(0.0, 0.0, 0.0) for s in store.submaps.values())
    state = submap_store.snapshot(store)
    back = submap_store.from_arrays(submap_store.to_arrays(state))
    assert back.equals(state)
    restored = submap_store.restore(back, BIG, store.config)
    poses = np.array([[p.x_m, p.y_m, p.theta_rad] for p in truth])
    for s in (store, restored):
        s.update_poses(0, poses)
    assert [s.pose for s in restored.submaps.values()] == [s.pose for s in store.submaps.values()]
    # A table of the earlier format (no frame columns): every frame is the node's.
    arrays = submap_store.to_arrays(state)
    arrays["submap_table"] = arrays["submap_table"][:, :-3]
    old = submap_store.from_arrays(arrays)
    assert all(r.frame_in_node == Pose2D(0.0, 0.0, 0.0) for r in old.records)
    assert [r.pose for r in old.records] == [r.pose for r in state.records]
