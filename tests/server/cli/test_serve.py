"""``server/cli/serve.py``: ``passwd``, the first-start admin, ``serve`` refusing a bad config."""

from __future__ import annotations

import io
from pathlib import Path

import pytest

from server.cli.main import main
from server.cli.serve import _ensure_admin
from server.http.auth import UserStore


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
