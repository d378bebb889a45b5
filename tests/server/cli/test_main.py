"""``server/cli/main.py``: every command group registered, device options imported only
for the device commands, handler exit codes passed through, Ctrl-C as 130."""

from __future__ import annotations

import argparse

import pytest

from server.cli import main as cli


def test_every_group_registers_its_commands() -> None:
    commands = cli.build_parser()._subparsers._group_actions[0].choices  # type: ignore[union-attr]
    assert set(commands) == {
        "serve",
        "passwd",
        "replay",
        "evaluate",
        "emulate",
        "probe",
        "sim-eval",
        "sim-autonomy",
        "bench",
    }


def test_device_options_only_for_the_device_commands() -> None:
    assert cli.build_parser("emulate").parse_args(["emulate", "laser", "--scip1"]).scip1
    with pytest.raises(SystemExit):
        cli.build_parser("serve").parse_args(["emulate", "laser", "--scip1"])
    assert cli.build_parser(None).parse_args(["probe", "plc", "--port", "x", "--timeout", "2"]).timeout == 2


def test_the_handlers_exit_code_is_returned_and_ctrl_c_is_130(monkeypatch: pytest.MonkeyPatch) -> None:
    from server.cli import sim

    def interrupted(_: argparse.Namespace) -> int:
        raise KeyboardInterrupt

    monkeypatch.setattr(sim, "_sim_eval", lambda _: 3)
    assert cli.main(["sim-eval"]) == 3
    monkeypatch.setattr(sim, "_sim_eval", interrupted)
    assert cli.main(["sim-eval"]) == 130


def test_no_command_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        cli.main([])
    assert exc.value.code == 2
    assert "required: COMMAND" in capsys.readouterr().err
