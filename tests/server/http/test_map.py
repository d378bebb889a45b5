"""Map downloads of ``server/http/map.py`` with keep-out zones, under the real app: the
keep-out mask as a nav2 PGM+YAML (golden bytes), inside the map zip, and across a restart."""

from __future__ import annotations

import io
import zipfile
from pathlib import Path

import numpy as np

from mapping import mapfiles
from mapping.grid import OccupancyGrid
from mapping.planning.keepout import KeepoutMask
from server.http.auth import COOKIE_NAME

#: An 8 x 6 map at 0.1 m, origin (-0.4, -0.2): free inside, a wall along the top row.
OCC = np.zeros((6, 8), np.int8)
OCC[5, :] = 100
#: Keep-outs: a rectangle over cells (4..5, 2) (its edges inside those cells) and a
#: zero-radius brush dot at the centre of cell (1, 4).
KEEPOUTS = [
    {"kind": "rect", "x0_m": 0.01, "y0_m": 0.01, "x1_m": 0.19, "y1_m": 0.04, "value": "keep-out"},
    {"kind": "brush", "points_m": [[-0.25, 0.25]], "radius_m": 0.0, "value": "keep-out"},
]
#: The PGM the mask must be: map_saver's header, rows from the top (y high) down;
#: keep-out black (0), everything else white (254).
_ROWS = [
    [254] * 8,  # row 5 (the wall: a map cell, not a keep-out)
    [254, 0, 254, 254, 254, 254, 254, 254],  # row 4: the dot at col 1
    [254] * 8,
    [254, 254, 254, 254, 0, 0, 254, 254],  # row 2: the rectangle, cols 4..5
    [254] * 8,
    [254] * 8,
]
GOLDEN_PGM = b"P5\n# CREATOR: amr-console 0.100 m/pix\n8 6\n255\n" + bytes(v for row in _ROWS for v in row)
GOLDEN_YAML = (
    b"image: keepout.pgm\nmode: trinary\nresolution: 0.1\norigin: [-0.4, -0.2, 0.0]\n"
    b"negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n"
)
EMPTY_PGM = GOLDEN_PGM[:-48] + bytes([254] * 48)


async def _no_devices(settings: object, runtime: object, stack: object) -> None:
    """No drivers: the uploaded map stays as it is."""


async def test_keepout_mask_downloads_as_nav2_pgm_yaml_and_survives_a_restart(tmp_path: Path) -> None:
    from tests.server.harness import OPERATOR, running_server

    state = tmp_path / "state"
    body = mapfiles.map_zip_bytes(OccupancyGrid.from_occupancy(OCC, 0.1, -0.4, -0.2))
    async with (
        running_server(state, start_devices=_no_devices) as srv,
        srv.http(cookies={COOKIE_NAME: await srv.login(OPERATOR)}) as c,
    ):
        r = await c.post("/api/map", files={"file": ("m.zip", body, "application/zip")})
        assert r.status_code == 200, r.text
        assert (await c.get("/api/map/keepout.pgm")).content == EMPTY_PGM
        map_before = (await c.get("/api/map.pgm")).content
        r = await c.post("/api/revisions", json={"shapes": KEEPOUTS, "note": "loading bay"})
        assert r.status_code == 201, r.text
        pgm = await c.get("/api/map/keepout.pgm")
        assert pgm.content == GOLDEN_PGM
        assert pgm.headers["content-disposition"] == 'attachment; filename="keepout.pgm"'
        assert (await c.get("/api/map/keepout.yaml")).content == GOLDEN_YAML
        # The keep-out is not a map edit: the map's own image is unchanged.
        assert (await c.get("/api/map.pgm")).content == map_before
        # The zip carries the map and the mask; uploading it back loads the map only.
        zipped = (await c.get("/api/map.zip")).content
        with zipfile.ZipFile(io.BytesIO(zipped)) as zf:
            assert sorted(zf.namelist()) == ["keepout.pgm", "keepout.yaml", "map.pgm", "map.yaml"]
            assert zf.read("keepout.pgm") == GOLDEN_PGM and zf.read("keepout.yaml") == GOLDEN_YAML
            assert zf.read("map.pgm") == map_before
        r = await c.post("/api/map", files={"file": ("again.zip", zipped, "application/zip")})
        assert r.status_code == 200, r.text
        assert (await c.get("/api/map.pgm")).content == map_before
    # nav2's reading of the file: occupied (keep-out) where we drew, nowhere else.
    (tmp_path / "keepout.pgm").write_bytes(GOLDEN_PGM)
    (tmp_path / "keepout.yaml").write_bytes(GOLDEN_YAML)
    mask = KeepoutMask.load(tmp_path / "keepout.yaml").mask
    assert sorted(zip(*np.nonzero(mask), strict=True)) == [(2, 4), (2, 5), (4, 1)]
    async with (
        running_server(state, start_devices=_no_devices, users=False) as srv,
        srv.http(cookies={COOKIE_NAME: await srv.login(OPERATOR)}) as c,
    ):
        assert (await c.get("/api/map/keepout.pgm")).content == GOLDEN_PGM  # kept
        assert (await c.post("/api/revisions/undo")).status_code == 200
        assert (await c.get("/api/map/keepout.pgm")).content == EMPTY_PGM
        assert (await c.post("/api/revisions/redo")).status_code == 200
        assert (await c.get("/api/map/keepout.pgm")).content == GOLDEN_PGM


async def test_keepout_downloads_need_a_session(tmp_path: Path) -> None:
    from tests.server.harness import running_server

    async with running_server(tmp_path / "state", start_devices=_no_devices) as srv, srv.http() as c:
        assert (await c.get("/api/map/keepout.pgm")).status_code == 401
        assert (await c.get("/api/map/keepout.yaml")).status_code == 401
