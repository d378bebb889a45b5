"""The HTTP API and pages under a real uvicorn: login, roles, origin/host checks, map files."""

from __future__ import annotations

import asyncio
import io
import zipfile
from collections.abc import AsyncIterator
from pathlib import Path

import httpx
import numpy as np
import pytest
import pytest_asyncio
import yaml
from PIL import Image

from mapping import mapfiles
from mapping.grid import OccupancyGrid
from server.http.auth import COOKIE_NAME
from tests.server.harness import OPERATOR, VIEWER, Running, running_server
from tests.util import MS

# One server for the module: these tests only read, or restore what they change.
pytestmark = pytest.mark.asyncio(loop_scope="module")


@pytest_asyncio.fixture(scope="module", loop_scope="module")
async def server(tmp_path_factory: pytest.TempPathFactory) -> AsyncIterator[Running]:
    async with running_server(Path(tmp_path_factory.mktemp("http")) / "state") as running:
        yield running


async def test_login_sets_a_strict_httponly_session_cookie(server: Running) -> None:
    async with server.http() as c:
        r = await c.post("/api/login", json={"username": OPERATOR[0], "password": OPERATOR[1]})
        assert r.status_code == 200 and r.json() == {"username": OPERATOR[0], "role": "operator"}
        cookie = r.headers["set-cookie"].lower()
        assert "httponly" in cookie and "samesite=strict" in cookie and "path=/" in cookie
        assert (await c.get("/api/session")).json()["role"] == "operator"
        status = (await c.get("/api/status")).json()
        assert set(status) >= {"pose", "map_version", "lease", "estop", "devices"}
        assert set(status["pose"]) == {"x_m", "y_m", "theta_rad"}
        assert status["lease"] is None and status["estop"] is False
        assert status["devices"]["laser"]["link"] == "connected"
        assert (await c.post("/api/logout")).status_code == 204
        c.cookies.set(COOKIE_NAME, cookie.split(";")[0].split("=", 1)[1])  # replay the old cookie
        assert (await c.get("/api/status")).status_code == 401


@pytest.mark.parametrize(
    "body",
    [
        {"username": OPERATOR[0], "password": "wrong-password"},
        {"username": "nobody", "password": "whatever-pw"},
    ],
)
async def test_login_failure_is_401(server: Running, body: dict[str, str]) -> None:
    async with server.http() as c:
        r = await c.post("/api/login", json=body)
        assert r.status_code == 401 and COOKIE_NAME not in r.cookies
        assert r.json()["detail"] == "wrong user name or password"


async def test_login_is_rate_limited(server: Running) -> None:
    from server.http.auth import UserStore

    UserStore(server.state_dir / "users.json").set_user("victim", "victim-password", "viewer")
    async with server.http() as c:
        codes = [
            (await c.post("/api/login", json={"username": "victim", "password": f"bad-{i}"})).status_code
            for i in range(6)
        ]
        assert codes == [401] * 5 + [429]
        r = await c.post("/api/login", json={"username": "victim", "password": "victim-password"})
        assert r.status_code == 429 and int(r.headers["retry-after"]) >= 1
        # other users from the same address are not locked out by one user's failures
        r = await c.post("/api/login", json={"username": VIEWER[0], "password": VIEWER[1]})
        assert r.status_code == 200


async def test_malformed_login_is_422(server: Running) -> None:
    async with server.http() as c:
        assert (await c.post("/api/login", json={"username": "x"})).status_code == 422
        assert (
            await c.post("/api/login", content=b"{", headers={"content-type": "application/json"})
        ).status_code == 422
        extra = {"username": "a", "password": "b", "admin": True}
        assert (await c.post("/api/login", json=extra)).status_code == 422


async def test_foreign_or_missing_origin_is_403(server: Running) -> None:
    cookie = await server.login(OPERATOR)
    for headers in ({"Origin": "http://evil.example"}, {"Origin": "null"}):
        async with server.http(headers=headers, cookies={COOKIE_NAME: cookie}) as c:
            r = await c.post("/api/login", json={"username": OPERATOR[0], "password": OPERATOR[1]})
            assert r.status_code == 403 and "Origin" in r.json()["detail"]
            assert (await c.post("/api/logout")).status_code == 403
            assert (await c.post("/api/revisions/undo")).status_code == 403
    async with httpx.AsyncClient(base_url=server.base, cookies={COOKIE_NAME: cookie}) as bare:
        r = await bare.post("/api/map/save")
        assert r.status_code == 403 and "missing" in r.json()["detail"]
        assert (await bare.get("/api/status")).status_code == 200  # reading needs no Origin


async def test_untrusted_host_is_refused(server: Running) -> None:
    async with server.http(headers={"Host": "evil.example"}) as c:
        assert (await c.get("/api/health")).status_code == 400


async def test_without_login_only_the_login_page(server: Running) -> None:
    async with httpx.AsyncClient(base_url=server.base) as c:
        r = await c.get("/")
        assert r.status_code == 303 and r.headers["location"] == "/login"
        assert (await c.get("/login")).status_code == 200
        assert (await c.get("/js/login.js")).status_code == 200
        assert (await c.get("/console.css")).status_code == 200
        assert (await c.get("/js/main.js")).status_code == 401
        assert (await c.get("/index.html")).status_code == 401
        for path in (
            "/api/status",
            "/api/map.pgm",
            "/api/map.npz",
            "/api/revisions",
            "/api/session",
            "/openapi.json",
        ):
            assert (await c.get(path)).status_code == 401, path
        assert (await c.get("/api/health")).json() == {"status": "ok"}
    async with server.http(cookies={COOKIE_NAME: await server.login(VIEWER)}) as c:
        r = await c.get("/")
        assert r.status_code == 200 and "<html" in r.text.lower()
        schema = (await c.get("/openapi.json")).json()
        assert {"/api/login", "/api/status", "/api/map.pgm", "/api/map", "/api/revisions"} <= set(
            schema["paths"]
        )
        js = await c.get("/js/main.js")
        assert js.status_code == 200 and "javascript" in js.headers["content-type"]
        assert (await c.get("/../server/auth.py")).status_code == 404
        assert (await c.get("/%2e%2e/server/auth.py")).status_code == 404
        assert (await c.get("/js/missing.js")).status_code == 404


async def test_viewer_cannot_change_things(server: Running) -> None:
    async with server.http(cookies={COOKIE_NAME: await server.login(VIEWER)}) as c:
        assert (await c.post("/api/map/save")).status_code == 403
        files = {"file": ("m.zip", b"PK", "application/zip")}
        assert (await c.post("/api/map", files=files)).status_code == 403
        assert (await c.post("/api/recording", json={"action": "start"})).status_code == 403


async def test_map_downloads_match_the_streamed_map(server: Running) -> None:
    async with server.http(cookies={COOKIE_NAME: await server.login(VIEWER)}) as c:
        server.runtime.sim.drop_laser()  # a still map, so the files agree with each other
        await asyncio.sleep(200 * MS)  # a scan in flight lands first
        occ = server.runtime.hub.stream.occupancy()
        g = server.runtime.mapper.grid
        pgm = (await c.get("/api/map.pgm")).content
        head = f"{g.width} {g.height}\n255\n".encode()
        assert pgm.startswith(b"P5\n") and head in pgm
        img = np.frombuffer(pgm[pgm.index(head) + len(head) :], np.uint8).reshape(g.height, g.width)
        want = np.full(occ.shape, 205, np.uint8)
        want[(occ >= 0) & (occ <= 20)] = 254
        want[occ >= 65] = 0
        assert np.array_equal(img, want[::-1])  # image row 0 = highest y
        meta = yaml.safe_load((await c.get("/api/map.yaml")).text)
        assert meta["free_thresh"] == 0.196 and meta["occupied_thresh"] == 0.65 and meta["negate"] == 0
        assert meta["origin"] == [pytest.approx(g.origin_x_m), pytest.approx(g.origin_y_m), 0.0]
        png = Image.open(io.BytesIO((await c.get("/api/map.png")).content))
        assert np.array_equal(np.asarray(png), want[::-1])
        z = zipfile.ZipFile(io.BytesIO((await c.get("/api/map.zip")).content))
        assert sorted(z.namelist()) == ["keepout.pgm", "keepout.yaml", "map.pgm", "map.yaml"]
        loaded = mapfiles.load_zip_bytes((await c.get("/api/map.zip")).content).occupancy()
        assert np.array_equal(loaded >= 65, occ >= 65)
        npz = np.load(io.BytesIO((await c.get("/api/map.npz")).content))
        assert npz["logodds"].shape == (g.height, g.width)
    server.runtime.sim.restore_laser()


async def test_downloads_include_revisions(server: Running) -> None:
    cookie = await server.login(OPERATOR)
    server.runtime.sim.drop_laser()
    await asyncio.sleep(200 * MS)
    g = server.runtime.mapper.grid
    x0, y0 = g.origin_x_m + 2.0, g.origin_y_m + 2.0
    shape = {"kind": "rect", "value": "occupied", "x0_m": x0, "y0_m": y0, "x1_m": x0 + 1.0, "y1_m": y0 + 1.0}
    async with server.http(cookies={COOKIE_NAME: cookie}) as c:
        r = await c.post("/api/revisions", json={"shapes": [shape]})
        assert r.status_code == 201, r.text
        loaded = mapfiles.load_zip_bytes((await c.get("/api/map.zip")).content).occupancy()
        npz = np.load(io.BytesIO((await c.get("/api/map.npz")).content))
    col, row = g.world_to_cell(x0 + 0.5, y0 + 0.5)  # type: ignore[misc]
    assert loaded[row, col] >= 65
    assert npz["known"][row, col] and npz["logodds"][row, col] > 2.0
    assert server.runtime.hub.stream.occupancy()[row, col] == 100
    server.runtime.sim.restore_laser()


_YAML = (
    b"image: m.pgm\nresolution: 0.1\norigin: [0, 0, 0]\nnegate: 0\n"
    b"occupied_thresh: 0.65\nfree_thresh: 0.196\n"
)


def _zip(files: dict[str, bytes]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for name, data in files.items():
            z.writestr(name, data)
    return buf.getvalue()


async def test_upload_a_known_map_and_continue_on_it(server: Running) -> None:
    occ = np.full((40, 60), -1, np.int8)
    occ[5:35, 5:55] = 0
    occ[5, 5:55] = 100
    body = mapfiles.map_zip_bytes(OccupancyGrid.from_occupancy(occ, 0.1, -3.0, -2.0))
    ws = await server.ws(await server.login(VIEWER))
    await ws.wait_type("MapSnapshot")
    n = len(ws.received)
    async with server.http(cookies={COOKIE_NAME: await server.login(OPERATOR)}) as c:
        r = await c.post("/api/map", files={"file": ("office.zip", body, "application/zip")})
        assert r.status_code == 200, r.text
        assert (r.json()["width"], r.json()["height"], r.json()["resolution_m"]) == (60, 40, 0.1)
        snap = await ws.wait_type("MapSnapshot", 3000, after=n)
        assert (snap["msg"].width, snap["msg"].height) == (60, 40)
        got = np.frombuffer(snap["msg"].cells, np.int8).reshape(40, 60)
        assert (got[5, 5:55] >= 65).all()
    await ws.close()


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (b"not a zip at all", "not a zip"),
        (_zip({"a.pgm": b"P5\n1 1\n255\n\x00"}), "expected one .yaml"),
        (_zip({"m.yaml": _YAML.replace(b"0.1", b"-1"), "m.pgm": b""}), "resolution"),
        (_zip({"m.yaml": _YAML.replace(b"[0, 0, 0]", b"[0, 0]"), "m.pgm": b""}), "origin"),
        (_zip({"m.yaml": _YAML}), "missing"),
        (_zip({"m.yaml": _YAML, "m.pgm": b"garbage"}), "m.pgm"),
        (_zip({"m.yaml": b": : :\n", "m.pgm": b""}), "YAML"),
    ],
)
async def test_upload_refuses_bad_maps_with_reason(server: Running, payload: bytes, reason: str) -> None:
    async with server.http(cookies={COOKIE_NAME: await server.login(OPERATOR)}) as c:
        version = server.runtime.hub.stream.version
        r = await c.post("/api/map", files={"file": ("x.zip", payload, "application/zip")})
        assert r.status_code == 422 and reason in r.json()["detail"], r.text
        assert server.runtime.hub.stream.version >= version  # the live map is untouched
        r = await c.post("/api/map", content=b"raw", headers={"content-type": "application/zip"})
        assert r.status_code == 422


async def test_a_corrupt_users_file_refuses_logins_with_a_reason_and_keeps_sessions(tmp_path: Path) -> None:
    async with running_server(tmp_path / "state") as srv:
        cookie = await srv.login(OPERATOR)
        path = srv.state_dir / "users.json"
        good = path.read_bytes()
        path.write_text('{"users": ')
        async with srv.http(cookies={COOKIE_NAME: cookie}) as c:
            r = await c.post("/api/login", json={"username": OPERATOR[0], "password": OPERATOR[1]})
            assert r.status_code == 503 and "users file" in r.json()["detail"]
            assert r.headers["retry-after"] == "5"
            assert str(srv.state_dir) not in r.text  # no server paths to an anonymous client
            assert (await c.get("/api/status")).status_code == 200  # the open session stands
            assert (await c.get("/api/session")).json()["username"] == OPERATOR[0]
        path.write_bytes(good)
        assert await srv.login(OPERATOR)  # fixed: logins work again
