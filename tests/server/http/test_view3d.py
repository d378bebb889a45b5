"""``GET /api/map/edits`` and ``GET/PUT /api/view3d`` under a real uvicorn (and, for the 3D
switch, a real viser server): hand-edited cells told apart from sensed ones in both views."""

from __future__ import annotations

import asyncio
import math
from pathlib import Path

import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from server.app_state import get_state
from server.http.view3d import edit_spans
from tests.server.harness import OPERATOR, VIEWER, running_server
from tests.util import MS

RECT = {"kind": "rect", "x0_m": 0.0, "y0_m": 0.0, "x1_m": 1.0, "y1_m": 0.5, "value": "occupied"}


def test_spans_golden() -> None:
    mask = np.array([[0, 1, 1, 0, 1], [0, 0, 0, 0, 0], [1, 1, 1, 1, 1]], dtype=bool)
    assert edit_spans(mask) == [(0, 1, 3), (0, 4, 5), (2, 0, 5)]


@given(arrays(np.bool_, st.tuples(st.integers(0, 12), st.integers(0, 12))))
def test_spans_rebuild_the_mask(mask: np.ndarray) -> None:
    back = np.zeros_like(mask)
    for r, a, b in edit_spans(mask):
        assert a < b
        back[r, a:b] = True
    assert (back == mask).all()


async def test_edits_are_listed_as_spans_of_the_rect(tmp_path: Path) -> None:
    async with running_server(tmp_path / "state") as srv:
        op = await srv.login(OPERATOR)
        vw = await srv.login(VIEWER)
        async with srv.http() as anon:
            assert (await anon.get("/api/map/edits")).status_code == 401
        async with srv.http(cookies={"amr_session": vw}) as c:
            empty = (await c.get("/api/map/edits")).json()
            assert empty["spans"] == [] and empty["cells"] == 0
        async with srv.http(cookies={"amr_session": op}) as c:
            assert (await c.post("/api/revisions", json={"shapes": [RECT]})).status_code == 201
        async with srv.http(cookies={"amr_session": vw}) as c:
            e = (await c.get("/api/map/edits")).json()
        res, ox, oy = e["resolution_m"], e["origin_x_m"], e["origin_y_m"]
        cols = range(math.floor((0.0 - ox) / res), math.ceil((1.0 - ox) / res))
        rows = range(math.floor((0.0 - oy) / res), math.ceil((0.5 - oy) / res))
        covered = {(r, c) for r, a, b in e["spans"] for c in range(a, b)}
        assert e["cells"] == len(covered) > 0
        # every marked cell is a cell of the rectangle, and most of the rectangle is marked
        assert all(r in rows and c in cols for r, c in covered)
        assert len(covered) >= 0.8 * len(rows) * len(cols)


async def test_the_3d_switch_needs_a_session_an_origin_and_a_bool(tmp_path: Path) -> None:
    async with running_server(tmp_path / "state", viz3d=True) as srv:
        viz = get_state(srv.app).viz
        assert viz is not None
        vw = await srv.login(VIEWER)
        op = await srv.login(OPERATOR)
        async with srv.http() as anon:
            assert (await anon.put("/api/view3d", json={"mark_edits": False})).status_code == 401
        async with srv.http(cookies={"amr_session": vw}, headers={"Origin": "http://evil.example"}) as c:
            assert (await c.put("/api/view3d", json={"mark_edits": False})).status_code == 403
        async with srv.http(cookies={"amr_session": vw}) as c:
            assert (await c.get("/api/view3d")).json() == {"available": True, "mark_edits": True}
            for bad in ({"mark_edits": "no"}, {"mark_edits": 0}, {}, {"mark_edits": True, "x": 1}):
                r = await c.put("/api/view3d", json=bad)
                assert r.status_code == 422, bad
            assert viz.mark_edits
        # a hand edit reaches the 3D view's map frame as marked cells
        async with srv.http(cookies={"amr_session": op}) as c:
            assert (await c.post("/api/revisions", json={"shapes": [RECT]})).status_code == 201
        for _ in range(1000):
            frame = viz.last_frame
            if frame is not None and frame.edited is not None and frame.edited.any():
                break
            await asyncio.sleep(10 * MS)
        assert frame is not None and frame.edited is not None and frame.edited.any()
        pushed = viz.maps_pushed
        async with srv.http(cookies={"amr_session": vw}) as c:
            r = await c.put("/api/view3d", json={"mark_edits": False})
            assert r.json() == {"available": True, "mark_edits": False}
        assert not viz.mark_edits
        for _ in range(500):  # the last map is pushed again at once, now unmarked
            if viz.maps_pushed > pushed:
                break
            await asyncio.sleep(10 * MS)
        assert viz.maps_pushed > pushed


async def test_the_3d_switch_answers_503_without_a_3d_view(tmp_path: Path) -> None:
    async with running_server(tmp_path / "state") as srv:
        vw = await srv.login(VIEWER)
        async with srv.http(cookies={"amr_session": vw}) as c:
            assert (await c.get("/api/view3d")).json() == {"available": False, "mark_edits": False}
            r = await c.put("/api/view3d", json={"mark_edits": True})
            assert r.status_code == 503 and "3D view is off" in r.json()["detail"]
