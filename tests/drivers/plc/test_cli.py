"""``amr-console emulate|probe plc``: a real emulator process and the probe against it."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from drivers.compass.emulator import CompassEmulator, FixedAttitude
from drivers.io.emulator_host import PtyHost
from drivers.plc.cli import probe_once
from drivers.plc.emulator import PlcEmulator
from drivers.plc.registers import PlcRegisterMap
from server.cli.main import main
from tests.util import emulator_process


async def test_probe_reads_without_writing() -> None:
    rmap = PlcRegisterMap()
    async with PlcEmulator(rmap) as emu:
        before = await emu.read_holding_commands()
        result = await probe_once(emu.url, rmap, timeout_s=0.5)
        assert await emu.read_holding_commands() == before
    assert result["units"] == [1, 2, 3, 4]
    assert "WATCHDOG_TRIPPED" in result["status_flags"]
    assert len(result["ir_counts"]) == 8 and result["ir_distance_m"][0] == pytest.approx(1.0, abs=0.02)


async def test_probe_of_a_compass_port_is_a_clear_failure() -> None:
    async with PtyHost(CompassEmulator(FixedAttitude(), "hmr3000", rate_hz=50.0)) as host:
        with pytest.raises(RuntimeError, match=r"corrupt reply|no answer within 100 ms"):
            await probe_once(host.path, PlcRegisterMap(), timeout_s=0.1)


def test_cli_probe_absent_and_bad_map(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["probe", "plc", "--port", str(tmp_path / "none")]) == 1
    assert "cannot open" in capsys.readouterr().err
    bad = tmp_path / "map.toml"
    bad.write_text("[plc]\nir_count = 'eight'\n")
    assert main(["probe", "plc", "--port", "/dev/null", "--map", str(bad)]) == 1
    assert "plc.ir_count" in capsys.readouterr().err


def test_cli_emulate_and_probe_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rmap = tmp_path / "map.toml"
    rmap.write_text("[plc]\nir_count = 4\ngps = 'none'\n")
    with emulator_process("plc", "--listen", "tcp://127.0.0.1:0", "--map", str(rmap)) as (url, _):
        assert url.startswith("socket://127.0.0.1:")
        assert main(["probe", "plc", "--port", url, "--map", str(rmap), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["units"] == [1, 2, 3] and len(result["ir_counts"]) == 4 and result["gps"] is None
