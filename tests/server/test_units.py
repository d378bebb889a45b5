"""Users and sessions, the hub's buffers, the CLI's passwd/admin bootstrap."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest

from mapping.grid import GridConfig, OccupancyGrid
from server.cli.main import main
from server.cli.serve import _ensure_admin
from server.http.auth import Auth, AuthError, RateLimiter, UserStore, hash_password, verify_password
from server.stream.hub import Hub
from server.stream.mapstream import MapStream

# ---------------------------------------------------------------- users, sessions


def test_scrypt_hash_verify() -> None:
    h = hash_password("correct horse", n=2**10)
    assert h.startswith("scrypt$1024$8$1$")
    assert verify_password("correct horse", h)
    assert not verify_password("correct horsE", h)
    assert not verify_password("x", "md5$abc")
    assert hash_password("same", n=2**10) != hash_password("same", n=2**10)  # salted


def test_user_store_validates_and_persists(tmp_path: Path) -> None:
    users = UserStore(tmp_path / "users.json")
    users.set_user("ada", "long enough pw", "viewer")
    with pytest.raises(AuthError, match="8 to"):
        users.set_user("bob", "short", "viewer")
    with pytest.raises(AuthError, match="user names"):
        users.set_user("bad name!", "long enough pw", "viewer")
    assert "long enough pw" not in (tmp_path / "users.json").read_text()
    again = UserStore(tmp_path / "users.json")
    assert again.authenticate("ada", "long enough pw") is not None
    assert again.authenticate("ada", "wrong password") is None
    assert again.authenticate("nobody", "long enough pw") is None
    assert (tmp_path / "users.json").stat().st_mode & 0o077 == 0


def test_sessions_expire_and_end(tmp_path: Path) -> None:
    now = [0]
    users = UserStore(tmp_path / "users.json")
    users.set_user("ada", "long enough pw", "operator")
    auth = Auth(users, b"k" * 32, frozenset(), session_max_age_s=10.0, clock=lambda: now[0])
    _, cookie = auth.create_session("ada")
    principal = auth.principal(cookie)
    assert principal is not None and principal.role == "operator"
    assert auth.principal(cookie[:-2] + "xx") is None  # tampered signature
    assert auth.principal(Auth(users, b"z" * 32, frozenset()).create_session("ada")[1]) is None
    now[0] = 11 * 10**9
    assert auth.principal(cookie) is None  # expired on the server side
    _, cookie2 = auth.create_session("ada")
    auth.end_session(cookie2)
    assert auth.principal(cookie2) is None


def test_rate_limiter_window() -> None:
    now = [0]
    rl = RateLimiter(2, 60.0, lambda: now[0])
    rl.fail(["k"])
    assert rl.retry_after_s(["k"]) is None
    rl.fail(["k"])
    wait = rl.retry_after_s(["k"])
    assert wait == pytest.approx(60.0)
    now[0] = 61 * 10**9
    assert rl.retry_after_s(["k"]) is None


# ---------------------------------------------------------------- hub and map stream


def _hub() -> tuple[Hub, OccupancyGrid]:
    grid = OccupancyGrid(GridConfig(width_cells=130, height_cells=70, resolution_m=0.1))
    return Hub(MapStream(lambda: grid)), grid


def test_state_topics_keep_only_the_latest_events_queue_in_full() -> None:
    hub, _ = _hub()
    ch = hub.connect("ada", "viewer")
    for i in range(50):
        hub.publish("Pose", f"pose {i}")
    for i in range(3):
        hub.publish_event(f"event {i}")
    batch = ch.take_batch()
    assert batch == ["event 0", "event 1", "event 2", "pose 49"]  # map held until released
    assert not ch.pending()


def test_event_queue_is_bounded_and_reports_drops() -> None:
    hub, _ = _hub()
    hub.max_events = 4
    ch = hub.connect("ada", "viewer")
    for i in range(10):
        hub.publish_event(f"e{i}")
    batch = ch.take_batch()
    assert "6 events dropped" in str(batch[0])
    assert batch[1:] == ["e6", "e7", "e8", "e9"]


def test_map_snapshot_then_merged_tiles_and_resume() -> None:
    hub, grid = _hub()
    ch = hub.connect("ada", "viewer")
    ch.take_batch()
    ch.release_map()
    first = ch.take_batch()
    assert isinstance(first[0], str) and '"MapInfo"' in first[0] and first[1][0] == 1  # type: ignore[index]
    v0 = hub.stream.version
    hub.map_changed([(0, 0)])
    hub.map_changed([(1, 0), (0, 0)])  # a slow client gets one frame with both tiles
    (frame,) = ch.take_batch()
    from server.stream import protocol_binary as pb

    tiles = pb.decode(frame)  # type: ignore[arg-type]
    assert isinstance(tiles, pb.MapTiles) and tiles.map_version == v0 + 2
    assert [(t.tile_col, t.tile_row) for t in tiles.tiles] == [(0, 0), (1, 0)]
    assert hub.stream.tiles_since(v0) == {(0, 0), (1, 0)}
    assert hub.stream.tiles_since(v0 + 1) == {(0, 0), (1, 0)}
    assert hub.stream.tiles_since(v0 + 2) == set()
    assert hub.stream.tiles_since(v0 + 5) is None  # from the future: snapshot
    ox, oy = grid.origin_x_m, grid.origin_y_m
    assert hub.stream.tiles_in_bounds((ox, oy, ox + 6.39, oy + 0.5)) == [(0, 0)]
    assert hub.stream.tiles_in_bounds((ox + 6.5, oy + 0.5, ox, oy)) == [(0, 0), (1, 0)]  # any corner order
    assert hub.stream.tiles_in_bounds((ox - 9, oy - 9, ox - 1, oy - 1)) == []  # off the grid
    assert np.array_equal(pb.cells_array(tiles.tiles[1].cells, 64, 64), grid.tile_occupancy(1, 0))


def test_too_many_clients_refused() -> None:
    hub, _ = _hub()
    hub.max_clients = 2
    hub.connect("a", "viewer")
    hub.connect("b", "viewer")
    with pytest.raises(OverflowError):
        hub.connect("c", "viewer")


# ---------------------------------------------------------------- CLI


def test_passwd_reads_stdin(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr("sys.stdin", io.StringIO("a good password\n"))
    assert main(["passwd", "ada", "--role", "viewer", "--state-dir", str(tmp_path)]) == 0
    assert "password set for ada (viewer)" in capsys.readouterr().out
    user = UserStore(tmp_path / "users.json").authenticate("ada", "a good password")
    assert user is not None and user.role == "viewer"
    monkeypatch.setattr("sys.stdin", io.StringIO("short\n"))
    assert main(["passwd", "ada", "--state-dir", str(tmp_path)]) == 1
    assert "8 to" in capsys.readouterr().err


def test_first_start_creates_admin_once(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _ensure_admin(tmp_path)
    out = capsys.readouterr().out
    password = out.split("password: ")[1].split()[0]
    user = UserStore(tmp_path / "users.json").authenticate("admin", password)
    assert user is not None and user.role == "operator"
    _ensure_admin(tmp_path)
    assert capsys.readouterr().out == ""  # printed once only


def test_serve_refuses_bad_config(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "amr.toml"
    f.write_text("[server]\nport = 'x'\n")
    assert main(["serve", "--config", str(f)]) == 2
    assert "server.port" in capsys.readouterr().err


def test_driver_callbacks_never_raise_into_the_driver() -> None:
    from mapping.config import RobotConfig
    from mapping.mapper import Mapper
    from server.control.runtime import RobotRuntime
    from server.control.safety import SafetyConfig
    from server.settings import InfraredSettings

    mapper = Mapper(RobotConfig())
    rt = RobotRuntime(mapper, Hub(MapStream(lambda: mapper.grid)), SafetyConfig(), InfraredSettings())
    rt.on_scan(object())  # no fields at all: a bug upstream, not a crash of the laser driver
    rt.on_telemetry(None)
    assert rt.callback_errors == 2
