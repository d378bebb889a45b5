"""``amr-console emulate|probe DEVICE`` (``server/cli/devices.py``): every device gets both
commands with the common options; emulate goes through the one shared runner. The
device-specific behaviour is tested in ``tests/drivers/<device>/test_cli.py``."""

from __future__ import annotations

import argparse
import importlib
import re
import signal
from pathlib import Path

import pytest

from server.cli import devices
from server.cli.main import main
from tests.util import MS, emulator_process


def parser(detailed: bool) -> argparse.ArgumentParser:
    top = argparse.ArgumentParser(prog="t")
    devices.register(top.add_subparsers(dest="command", required=True), detailed=detailed)
    return top


@pytest.mark.parametrize("device", devices.DEVICES)
def test_every_device_has_emulate_and_probe_with_the_common_options(device: str) -> None:
    args = parser(detailed=False).parse_args(["emulate", device, "--listen", "tcp://127.0.0.1:0"])
    assert (args.device, args.pty, args.listen) == (device, False, "tcp://127.0.0.1:0")
    args = parser(detailed=False).parse_args(["probe", device, "--port", "/dev/null", "--json"])
    assert (args.device, args.port, args.json) == (device, "/dev/null", True)
    module = importlib.import_module(f"drivers.{device}.cli")
    assert callable(module.make_emulator) and callable(module.probe)
    assert not hasattr(module, "emulate")  # the runner is shared, not copied per device


def test_pty_and_listen_exclude_each_other(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        parser(detailed=False).parse_args(["emulate", "laser", "--pty", "--listen", "tcp://127.0.0.1:1"])
    assert "not allowed with argument" in capsys.readouterr().err


def test_device_options_only_when_detailed() -> None:
    assert parser(detailed=True).parse_args(["emulate", "laser", "--scene", "box"]).scene == ["box"]
    with pytest.raises(SystemExit):
        parser(detailed=False).parse_args(["emulate", "laser", "--scene", "box"])


def test_probe_requires_a_port() -> None:
    with pytest.raises(SystemExit):
        parser(detailed=True).parse_args(["probe", "plc"])


@pytest.mark.parametrize("device", devices.DEVICES)
def test_every_emulator_announces_where_it_listens_and_stops_on_sigint(device: str) -> None:
    with emulator_process(device, "--listen", "tcp://127.0.0.1:0") as (where, proc):
        assert re.fullmatch(r"socket://127\.0\.0\.1:\d+", where), where
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=10_000 * MS) == 0  # Ctrl-C is a clean exit


def test_a_bad_register_map_stops_the_plc_emulator_with_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "map.toml"
    bad.write_text("[plc]\nword_order = 'sideways'\n")
    assert main(["emulate", "plc", "--pty", "--map", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("emulate plc: plc.word_order: ") and "sideways" in err  # one line, names the key
