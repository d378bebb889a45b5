"""Sessions kept in the state dir: a restart logs nobody out; logout and a password change
revoke; expiry survives a restart of the monotonic clock."""

from __future__ import annotations

import json
import stat
from pathlib import Path

from server.app import USERS_FILE
from server.http.auth import Auth, UserStore
from server.http.session_store import SESSIONS_FILE, SessionFile
from server.http.sessions import session_key
from tests.server.harness import VIEWER, running_server

S = 1_000_000_000


class Clocks:
    def __init__(self, mono: int, wall: int) -> None:
        self.mono, self.wall = mono, wall

    def advance(self, ns: int) -> None:
        self.mono += ns
        self.wall += ns


def _users(tmp_path: Path) -> UserStore:
    users = UserStore(tmp_path / USERS_FILE)
    users.set_user("olga", "operator-pass-1", "operator")
    return users


def _auth(tmp_path: Path, users: UserStore, clocks: Clocks) -> Auth:
    sessions = SessionFile(
        tmp_path / SESSIONS_FILE, clock=lambda: clocks.mono, wall_clock=lambda: clocks.wall
    )
    return Auth(
        users, b"k" * 48, frozenset(), session_max_age_s=3600.0, clock=lambda: clocks.mono, sessions=sessions
    )


def test_a_session_survives_a_restart_even_when_the_monotonic_clock_restarts(tmp_path: Path) -> None:
    users = _users(tmp_path)
    clocks = Clocks(mono=5_000 * S, wall=1_700_000_000 * S)
    _, cookie = _auth(tmp_path, users, clocks).create_session("olga")
    assert stat.S_IMODE((tmp_path / SESSIONS_FILE).stat().st_mode) == 0o600
    # a reboot: the monotonic clock starts again near zero, 10 minutes of wall time later
    clocks = Clocks(mono=1 * S, wall=clocks.wall + 600 * S)
    again = _auth(tmp_path, users, clocks)
    p = again.principal(cookie)
    assert p is not None and p.username == "olga"
    # it still expires one hour after login, not one hour after the restart
    clocks.advance(2_999 * S)
    assert again.principal(cookie) is not None
    clocks.advance(2 * S)
    assert again.principal(cookie) is None


def test_logout_revokes_on_disk_too(tmp_path: Path) -> None:
    users = _users(tmp_path)
    clocks = Clocks(mono=0, wall=1_700_000_000 * S)
    auth = _auth(tmp_path, users, clocks)
    _, cookie = auth.create_session("olga")
    auth.end_session(cookie)
    assert json.loads((tmp_path / SESSIONS_FILE).read_text())["sessions"] == {}
    assert _auth(tmp_path, users, clocks).principal(cookie) is None


def test_a_password_change_revokes_while_running_and_while_stopped(tmp_path: Path) -> None:
    users = _users(tmp_path)
    clocks = Clocks(mono=0, wall=1_700_000_000 * S)
    auth = _auth(tmp_path, users, clocks)
    _, live = auth.create_session("olga")
    users.set_user("olga", "a-new-password", "operator")
    assert auth.principal(live) is None  # while running
    _, offline = auth.create_session("olga")
    users.set_user("olga", "yet-another-one", "operator")  # as `amr-console passwd` while stopped
    assert _auth(tmp_path, users, clocks).principal(offline) is None
    assert json.loads((tmp_path / SESSIONS_FILE).read_text())["sessions"] == {}


def test_the_file_holds_only_hashes_of_the_session_ids(tmp_path: Path) -> None:
    users = _users(tmp_path)
    clocks = Clocks(mono=0, wall=1_700_000_000 * S)
    sid, cookie = _auth(tmp_path, users, clocks).create_session("olga")
    text = (tmp_path / SESSIONS_FILE).read_text()
    doc = json.loads(text)
    assert doc["format"] == 2 and list(doc["sessions"]) == [session_key(sid)]
    assert sid not in text  # a leaked file gives no live cookie
    # the id taken from the file is no session: a cookie signed for it is refused
    forged = _auth(tmp_path, users, clocks)._signer.dumps(session_key(sid))
    assert _auth(tmp_path, users, clocks).principal(forged) is None
    assert _auth(tmp_path, users, clocks).principal(cookie) is not None


def test_a_first_format_file_is_migrated_and_its_sessions_kept(tmp_path: Path) -> None:
    users = _users(tmp_path)
    clocks = Clocks(mono=0, wall=1_700_000_000 * S)
    sid, cookie = _auth(tmp_path, users, clocks).create_session("olga")
    path = tmp_path / SESSIONS_FILE
    row = json.loads(path.read_text())["sessions"][session_key(sid)]
    # as the previous release wrote it: no "format", raw ids as keys
    path.write_text(json.dumps({"sessions": {sid: row, "stale-id": {**row, "expires_wall_ns": 1}}}))
    auth = _auth(tmp_path, users, clocks)
    p = auth.principal(cookie)
    assert p is not None and p.username == "olga"
    text = path.read_text()
    assert sid not in text and json.loads(text) == {"format": 2, "sessions": {session_key(sid): row}}
    # and revocation still works on the migrated session
    auth.end_session(cookie)
    assert json.loads(path.read_text())["sessions"] == {}


def test_unknown_formats_and_bad_keys_are_dropped(tmp_path: Path) -> None:
    users = _users(tmp_path)
    clocks = Clocks(mono=0, wall=1_700_000_000 * S)
    sid, cookie = _auth(tmp_path, users, clocks).create_session("olga")
    path = tmp_path / SESSIONS_FILE
    doc = json.loads(path.read_text())
    row = doc["sessions"][session_key(sid)]
    path.write_text(json.dumps({"format": 3, "sessions": doc["sessions"]}))
    assert _auth(tmp_path, users, clocks).principal(cookie) is None  # a newer format: not guessed at
    path.write_text(json.dumps({"format": 2, "sessions": {"not-a-hash": row, session_key(sid): row}}))
    assert _auth(tmp_path, users, clocks).principal(cookie) is not None
    assert list(json.loads(path.read_text())["sessions"]) == [session_key(sid)]


def test_a_corrupt_file_starts_empty_and_is_replaced(tmp_path: Path) -> None:
    users = _users(tmp_path)
    (tmp_path / SESSIONS_FILE).write_text("{not json")
    clocks = Clocks(mono=0, wall=1_700_000_000 * S)
    auth = _auth(tmp_path, users, clocks)
    _, cookie = auth.create_session("olga")
    assert auth.principal(cookie) is not None
    assert len(json.loads((tmp_path / SESSIONS_FILE).read_text())["sessions"]) == 1


async def test_a_real_restart_keeps_the_login(tmp_path: Path) -> None:
    state = tmp_path / "state"
    async with running_server(state) as srv:
        cookie = await srv.login(VIEWER)
        first = await srv.ws(cookie)
        hello1 = await first.wait_type("Hello")
        await first.close()
    async with running_server(state, users=False) as srv:
        async with srv.http(cookies={"amr_session": cookie}) as c:
            assert (await c.get("/api/status")).status_code == 200
        ws = await srv.ws(cookie)
        hello2 = await ws.wait_type("Hello")
        assert hello2["user"] == VIEWER[0]
        assert hello2["server_id"] and hello2["server_id"] != hello1["server_id"]
        await ws.close()
        # logging out really ends it for the next start too
        async with srv.http(cookies={"amr_session": cookie}) as c:
            assert (await c.post("/api/logout")).status_code in (200, 204)
    async with running_server(state, users=False) as srv, srv.http(cookies={"amr_session": cookie}) as c:
        assert (await c.get("/api/status")).status_code == 401
