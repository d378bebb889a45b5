"""``server/http/auth.py``: scrypt passwords, the user store, signed sessions, the rate limiter."""

from __future__ import annotations

from pathlib import Path

import pytest

from server.errors import AuthError
from server.http.auth import Auth, UserStore, hash_password, verify_password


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


@pytest.mark.parametrize(
    "content", ["{", '{"users": []}', '{"users": {"ada": {"role": "root", "hash": "x"}}}']
)
def test_a_file_gone_corrupt_keeps_the_last_good_table_and_says_why(
    tmp_path: Path, content: str, caplog: pytest.LogCaptureFixture
) -> None:
    path = tmp_path / "users.json"
    users = UserStore(path)
    users.set_user("ada", "long enough pw", "operator")
    good = path.read_text()
    assert users.refresh() is None
    path.write_text(content + " " * 64)  # a bad hand edit while the server runs
    with caplog.at_level("ERROR"):
        assert users.get("ada") is not None  # the last good table stays in force
        assert users.get("ada") is not None
    problem = users.refresh()
    assert problem is not None and ("corrupt" in problem or "unknown role" in problem)
    assert caplog.text.count("keeping the last good user table") == 1  # logged once, not per call
    path.write_text(good)
    assert users.refresh() is None and users.get("ada") is not None
    # Corrupt from the start: no table to keep, so the store (and the server) refuses to start.
    path.write_text(content)
    with pytest.raises(AuthError):
        UserStore(path)
