"""``server/http/sessions.py`` with ``Auth``: a session ends when what it was granted changes."""

from __future__ import annotations

from pathlib import Path

from server.http.auth import Auth, UserStore
from server.http.sessions import Session, SessionStore, credential_of, session_key


def _auth(tmp_path: Path) -> tuple[Auth, UserStore, list[tuple[str, str]]]:
    users = UserStore(tmp_path / "users.json")
    users.set_user("ada", "long enough pw", "operator")
    users.set_user("bob", "long enough pw", "viewer")
    auth = Auth(users, b"k" * 32, frozenset())
    revoked: list[tuple[str, str]] = []
    auth.sessions.listeners.append(lambda s, why: revoked.append((s.username, why)))
    return auth, users, revoked


def test_password_role_and_removal_each_revoke(tmp_path: Path) -> None:
    auth, _, revoked = _auth(tmp_path)
    _, a1 = auth.create_session("ada")
    _, b1 = auth.create_session("bob")
    other = UserStore(tmp_path / "users.json")  # another process: amr-console passwd
    other.set_user("ada", "a new password", "operator")
    assert auth.sweep() == 1 and revoked == [("ada", "password changed")]
    assert auth.principal(a1) is None and auth.principal(b1) is not None
    _, a2 = auth.create_session("ada")
    other.set_user("ada", "a new password", "viewer")
    assert auth.principal(a2) is None and revoked[-1] == ("ada", "role changed to viewer")
    assert other.remove_user("bob")
    assert auth.sweep() == 1 and revoked[-1] == ("bob", "user removed")
    assert len(auth.sessions) == 0


def test_logout_revokes_and_tells_the_listeners(tmp_path: Path) -> None:
    auth, _, revoked = _auth(tmp_path)
    _, cookie = auth.create_session("ada")
    auth.end_session(cookie)
    assert revoked == [("ada", "logged out")] and auth.principal(cookie) is None
    auth.end_session(cookie)  # twice: nothing more
    assert revoked == [("ada", "logged out")]


def test_store_is_plain_data() -> None:
    store = SessionStore()
    s = Session(session_key("sid"), "ada", "operator", credential_of("scrypt$x"), 10)
    store.add(s)
    assert store.get(session_key("sid")) == s and list(store.items()) == [s]
    assert store.get("sid") is None  # keyed by the hash, never the id
    store.revoke(session_key("sid"), "why")
    assert store.get(session_key("sid")) is None and credential_of("a") != credential_of("b")
    # golden: SHA-256 of the id, hex
    assert session_key("abc") == "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
