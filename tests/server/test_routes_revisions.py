"""The /api/revisions HTTP API under a real uvicorn: roles, Origin, validation, history."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import numpy as np
import pytest
import uvicorn
from fastapi import FastAPI

from server.auth import COOKIE_NAME, Auth, UserStore
from server.revisions import RevisionStore
from server.routes_revisions import router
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
    app.state.auth = auth
    app.state.revisions = store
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
