"""The link trail on disk: round trip, bound, bad files, and the TrailSaver's writes."""

from __future__ import annotations

import json
from collections import deque
from pathlib import Path

from hypothesis import given
from hypothesis import strategies as st

from server.control.link import TrailPoint
from server.control.link_trail_store import TRAIL_FILE, TrailSaver, encode_trail, load_trail, save_trail
from server.maps.persistence import MAP_FILE
from server.settings import Settings
from tests.server.control.test_autonomy import _goal_and_move, console, wait_state
from tests.server.harness import running_server

P1 = TrailPoint(10, 1.5, -2.25, True, 0.012, 0.05, -61.0)
P2 = TrailPoint(20, 1.75, -2.25, False, None, 0.4, None)


def test_golden_bytes_and_back(tmp_path: Path) -> None:
    text = encode_trail([P1, P2])
    assert text == (
        '{"version":1,"points":[[10,1.5,-2.25,true,0.012,0.05,-61.0],[20,1.75,-2.25,false,null,0.4,null]]}'
    )
    path = tmp_path / "t.json"
    save_trail(path, [P1, P2])
    assert load_trail(path, 100) == [P1, P2]


def test_only_the_newest_points_up_to_the_bound(tmp_path: Path) -> None:
    path = tmp_path / "t.json"
    points = [TrailPoint(i, float(i), 0.0, i % 2 == 0, None, None, None) for i in range(10)]
    save_trail(path, points)
    assert load_trail(path, 3) == points[-3:]


def test_missing_unreadable_and_malformed(tmp_path: Path) -> None:
    path = tmp_path / "t.json"
    assert load_trail(path, 10) == []
    path.write_text("{not json")
    assert load_trail(path, 10) == []
    path.write_text(json.dumps({"version": 2, "points": []}))
    assert load_trail(path, 10) == []
    rows = [
        [1, 0.0, 0.0, True, None, None, None],
        [2, "x", 0.0, True, None, None, None],
        [3, 1.0, None, True, None, None, None],
        "bad",
        [4.5, 0.0, 0.0, True, None, None, None],
        [5, 1.0, 2.0, 1, None, None, None],
        [6, 2.0, 2.0, False, float("nan"), None, None],
    ]
    path.write_text(json.dumps({"version": 1, "points": rows}))
    assert load_trail(path, 10) == [TrailPoint(1, 0.0, 0.0, True, None, None, None)]


@given(st.binary(max_size=300))
def test_random_bytes_never_raise(data: bytes) -> None:
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "t.json"
        path.write_bytes(data)
        assert isinstance(load_trail(path, 10), list)


async def test_saver_writes_only_changes_and_the_last_state_on_close(tmp_path: Path) -> None:
    path = tmp_path / "t.json"
    trail: deque[TrailPoint] = deque(maxlen=5)
    saver = TrailSaver(path, trail)
    saver.save_soon()
    assert saver.saves == 0 and not path.exists()  # nothing to save
    trail.append(P1)
    saver.save_soon()
    saver.save_soon()  # one write under way: not a second one
    assert saver.saves == 1
    await saver.close()
    assert load_trail(path, 10) == [P1] and saver.saves == 1
    trail.append(P2)
    await saver.close()
    assert load_trail(path, 10) == [P1, P2] and saver.saves == 2


async def test_a_restart_on_the_saved_map_keeps_the_trail_and_a_fresh_map_drops_it(tmp_path: Path) -> None:
    state = tmp_path / "state"
    async with running_server(state, Settings()) as server, console(server) as con:
        auto = server.runtime.autonomy
        assert auto is not None
        await _goal_and_move(server, con, 1.5)
        await wait_state(con.ws, ("succeeded", "failed"), 60000, "goal end")
        assert len(auto.link.trail) >= 3
    saved = load_trail(state / TRAIL_FILE, 10_000)
    assert len(saved) >= 3  # written at the clean stop
    async with running_server(state, Settings()) as server:
        auto = server.runtime.autonomy
        assert auto is not None
        # The saved map continues, so does its trail (nothing recorded while not localized).
        assert not server.runtime.localization.localized
        assert list(auto.link.trail) == saved
    (state / MAP_FILE).unlink()
    async with running_server(state, Settings()) as server:
        auto = server.runtime.autonomy
        assert auto is not None
        assert list(auto.link.trail)[: len(saved)] != saved  # a fresh map: a fresh trail
