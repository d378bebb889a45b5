"""The CLI dispatcher registers every subcommand group."""

from __future__ import annotations

import pytest

from server.cli.main import build_parser, main


def test_unknown_command_exits_with_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["no-such-command"])
    assert exc.value.code == 2
    assert "invalid choice" in capsys.readouterr().err


def test_bench_is_registered() -> None:
    args = build_parser().parse_args(["bench", "--json", "--quick"])
    assert args.command == "bench" and args.json and args.quick
