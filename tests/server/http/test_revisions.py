"""The /api/revisions HTTP API under a real uvicorn: roles, Origin, validation, history."""

from __future__ import annotations

import asyncio
import re
from collections.abc import AsyncIterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import numpy as np
import pytest
import uvicorn
from fastapi import FastAPI

from server.app_state import get_state
from server.http.auth import COOKIE_NAME, Auth, UserStore
from server.http.revisions import router
from server.maps.revisions import RevisionStore
from tests.util import MS, free_port

RECT = {"kind": "rect", "x0_m": 0.0, "y0_m": 0.0, "x1_m": 1.0, "y1_m": 1.0, "value": "occupied"}


@dataclass
class Site:
    base: str
    origin: str
    store: RevisionStore
    changes: list[tuple[float, float, float, float]]
    operator: dict[str, str]
    viewer: dict[str, str]


@pytest.fixture
async def site(tmp_path: Path) -> AsyncIterator[Site]:
    port = free_port()
    origin = f"http://127.0.0.1:{port}"
    users = UserStore(tmp_path / "users.json")
    users.set_user("olga", "operator-pw", "operator")
    users.set_user("vic", "viewer-pw1", "viewer")
    auth = Auth(users, b"k" * 32, frozenset({origin}))
    changes: list[tuple[float, float, float, float]] = []
    store = RevisionStore(tmp_path / "revisions.json", on_change=changes.append)
    app = FastAPI()
    shared = get_state(app)
    shared.auth, shared.revisions = auth, store
    app.include_router(router)
    config = uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning", lifespan="off")
    server = uvicorn.Server(config)
    task = asyncio.create_task(server.serve())
    async with asyncio.timeout(5000 * MS):
        while not server.started:  # noqa: ASYNC110 (uvicorn offers only this flag)
            await asyncio.sleep(10 * MS)
    op = {COOKIE_NAME: auth.create_session("olga")[1]}
    vw = {COOKIE_NAME: auth.create_session("vic")[1]}
    try:
        yield Site(origin, origin, store, changes, op, vw)
    finally:
        server.should_exit = True
        await task


def client(site: Site, cookies: dict[str, str] | None, origin: str | None = "same") -> httpx.AsyncClient:
    headers = {} if origin is None else {"Origin": site.origin if origin == "same" else origin}
    return httpx.AsyncClient(base_url=site.base, cookies=cookies, headers=headers, timeout=5000 * MS)


async def test_operator_commits_and_everyone_reads(site: Site) -> None:
    async with client(site, site.operator) as op, client(site, site.viewer) as vw:
        r = await op.post("/api/revisions", json={"shapes": [RECT], "note": "shelf"})
        assert r.status_code == 201, r.text
        body = r.json()
        assert body["version"] == 1 and body["can_undo"] and not body["can_redo"]
        assert body["revision"]["author"] == "olga" and body["revision"]["note"] == "shelf"
        assert body["revision"]["bounds_m"] == [0.0, 0.0, 1.0, 1.0]
        listing = (await vw.get("/api/revisions")).json()
        assert [rev["id"] for rev in listing["revisions"]] == [1]
        assert listing["revisions"][0]["shapes"][0]["kind"] == "rect"
        assert (await vw.get("/api/revisions/1")).json()["author"] == "olga"
    assert site.changes == [(0.0, 0.0, 1.0, 1.0)]
    out = site.store.overlay(np.full((2, 2), -1, dtype=np.int8), 0.0, 0.0, 1.0)
    assert out[0, 0] == 100 and out[1, 1] == -1


async def test_refusals_have_reasons_and_change_nothing(site: Site) -> None:
    async with (
        client(site, None) as anon,
        client(site, site.viewer) as vw,
        client(site, site.operator, origin="http://evil.example") as evil,
        client(site, site.operator, origin=None) as no_origin,
        client(site, site.operator) as op,
    ):
        r = await anon.get("/api/revisions")
        assert r.status_code == 401 and "not logged in" in r.text
        r = await vw.post("/api/revisions", json={"shapes": [RECT]})
        assert r.status_code == 403 and "operators only" in r.text
        r = await evil.post("/api/revisions", json={"shapes": [RECT]})
        assert r.status_code == 403 and "Origin" in r.text
        r = await no_origin.post("/api/revisions/undo")
        assert r.status_code == 403
        r = await op.post("/api/revisions", json={"shapes": []})
        assert r.status_code == 422
        r = await op.post("/api/revisions", json={"shapes": [{**RECT, "value": "grey"}]})
        assert r.status_code == 422
        r = await op.post("/api/revisions", json={"shapes": [{**RECT, "x1_m": 900.0}]})
        assert r.status_code == 422 and "larger than" in r.json()["detail"]
        r = await op.post(
            "/api/revisions",
            content=b'{"shapes":[{"kind":"rect","x0_m":0,"y0_m":0,"x1_m":NaN,"y1_m":1,"value":"free"}]}',
            headers={"content-type": "application/json"},
        )
        assert r.status_code == 422
        r = await op.post("/api/revisions", json={"shapes": [{**RECT, "extra": 1}]})
        assert r.status_code == 422
        r = await op.post("/api/revisions", content=b"not json", headers={"content-type": "application/json"})
        assert r.status_code == 422
        r = await op.post("/api/revisions/undo")
        assert r.status_code == 409 and r.json()["detail"] == "nothing to undo"
        r = await op.post("/api/revisions/7/revert")
        assert r.status_code == 404 and "no revision 7" in r.text
        assert (await op.get("/api/revisions/x")).status_code == 422
    assert site.store.version == 0 and site.changes == []


async def test_undo_redo_revert_restore_over_http(site: Site) -> None:
    async with client(site, site.operator) as op:
        line = {"kind": "line", "p0_m": [0.5, 0.5], "p1_m": [1.5, 0.5], "width_m": 0.1, "value": "free"}
        brush = {"kind": "brush", "points_m": [[0.5, 1.5]], "radius_m": 0.2, "value": "occupied"}
        assert (await op.post("/api/revisions", json={"shapes": [line]})).status_code == 201
        assert (await op.post("/api/revisions", json={"shapes": [brush]})).status_code == 201
        r = await op.post("/api/revisions/undo")
        assert r.json()["revision"]["id"] == 2 and r.json()["can_redo"]
        r = await op.post("/api/revisions/redo")
        assert r.json()["revision"]["active"] and not r.json()["can_redo"]
        r = await op.post("/api/revisions/1/revert")
        assert r.status_code == 200 and r.json()["revision"]["reverted_by"] == "olga"
        assert (await op.post("/api/revisions/1/revert")).status_code == 409
        r = await op.post("/api/revisions/1/restore")
        assert r.json()["revision"]["active"]
        assert (await op.post("/api/revisions/1/restore")).status_code == 409
        listing = (await op.get("/api/revisions")).json()
    assert listing["version"] == 6
    assert [rev["active"] for rev in listing["revisions"]] == [True, True]
    out = site.store.overlay(np.full((2, 2), -1, dtype=np.int8), 0.0, 0.0, 1.0)
    np.testing.assert_array_equal(out, np.array([[0, 0], [100, -1]], dtype=np.int8))


# --- inside the real app: streamed, downloaded, kept across a restart -------------------------


async def _no_devices(settings: object, runtime: object, stack: object) -> None:
    """No drivers: the map stays as it is, so only the revision changes it."""


def _pgm_cell(pgm: bytes, col: int, row: int) -> int:
    """One pixel of a binary PGM (P5, comments allowed) at map cell (col, row)."""
    m = re.match(rb"P5\s+(?:#[^\n]*\n\s*)*(\d+)\s+(\d+)\s+(\d+)\s", pgm)
    assert m, pgm[:40]
    w, h = int(m.group(1)), int(m.group(2))
    return pgm[m.end() + (h - 1 - row) * w + col]  # PGM row 0 is the map's top


async def test_edits_are_streamed_downloaded_and_survive_a_restart(tmp_path: Path) -> None:
    from tests.server.harness import OPERATOR, running_server

    state = tmp_path / "state"
    async with running_server(state, start_devices=_no_devices) as srv:
        cookie = await srv.login(OPERATOR)
        async with srv.http(cookies={COOKIE_NAME: cookie}) as c:
            info = (await c.get("/api/map")).json()
            col, row = info["width"] // 2 + 3, info["height"] // 2 - 5
            res, ox, oy = info["resolution_m"], info["origin_x_m"], info["origin_y_m"]
            x, y = ox + (col + 0.5) * res, oy + (row + 0.5) * res
            assert _pgm_cell((await c.get("/api/map.pgm")).content, col, row) == 205  # unknown
            ws = await srv.ws(cookie)
            await ws.wait_type("MapSnapshot")
            seen = len(ws.received)
            shape = {"kind": "brush", "points_m": [[x, y]], "radius_m": 0.0, "value": "occupied"}
            r = await c.post("/api/revisions", json={"shapes": [shape], "note": "pillar"})
            assert r.status_code == 201, r.text
            tiles = (await ws.wait_type("MapTiles", after=seen))["msg"]
            cells = {
                (t.col0 + i % t.w, t.row0 + i // t.w): v
                for t in tiles.tiles
                for i, v in enumerate(np.frombuffer(t.cells, dtype=np.int8))
            }
            assert cells[(col, row)] == 100 and cells.get((col + 1, row)) != 100
            assert _pgm_cell((await c.get("/api/map.pgm")).content, col, row) == 0  # occupied
            await ws.close()
    async with running_server(state, start_devices=_no_devices, users=False) as srv:
        cookie = await srv.login(OPERATOR)
        async with srv.http(cookies={COOKIE_NAME: cookie}) as c:
            listing = (await c.get("/api/revisions")).json()
            assert [(r["note"], r["author"], r["active"]) for r in listing["revisions"]] == [
                ("pillar", "olga", True)
            ]
            assert _pgm_cell((await c.get("/api/map.pgm")).content, col, row) == 0
            assert (await c.post("/api/revisions/undo")).status_code == 200
            assert _pgm_cell((await c.get("/api/map.pgm")).content, col, row) == 205
