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


def test_command_line_options_override_the_settings_file(tmp_path: Path) -> None:
    from server.cli.main import build_parser
    from server.cli.serve import _load

    f = tmp_path / "amr.toml"
    f.write_text('[server]\nhost = "0.0.0.0"\nport = 8443\n')
    state = str(tmp_path / "s")
    argv = ["serve", "--config", str(f), "--port", "9000", "--pose", "odometry", "--state-dir", state]
    args = build_parser("serve").parse_args(argv)
    settings = _load(args)
    assert settings.server.host == "0.0.0.0"  # from the file
    assert settings.server.port == 9000  # the flag wins
    assert settings.server.pose_source == "odometry"
    assert str(settings.state_dir) == state
    defaults = _load(build_parser("serve").parse_args(["serve", "--sim"]))
    assert defaults.server.port == 8000 and defaults.use_sim


def test_passwd_keeps_the_role_of_an_existing_user(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr("sys.stdin", io.StringIO("first password\n"))
    assert main(["passwd", "eve", "--role", "viewer", "--state-dir", str(tmp_path)]) == 0
    monkeypatch.setattr("sys.stdin", io.StringIO("second password\n"))
    assert main(["passwd", "eve", "--state-dir", str(tmp_path)]) == 0
    assert "password set for eve (viewer)" in capsys.readouterr().out.splitlines()[-1]
    user = UserStore(tmp_path / "users.json").authenticate("eve", "second password")
    assert user is not None and user.role == "viewer"
