"""``amr-console emulate|probe compass``: a real emulator process and the probe against it."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from drivers.compass.cli import probe_once
from drivers.compass.emulator import CompassEmulator, FixedAttitude
from drivers.compass.types import COMPASS_FORMATS, CompassFormat
from drivers.io.emulator_host import PtyHost
from server.cli.main import main
from tests.util import MS, emulator_process


@pytest.mark.parametrize("fmt", COMPASS_FORMATS)
async def test_probe_reads_identity_and_one_reading(fmt: CompassFormat) -> None:
    emulator = CompassEmulator(FixedAttitude(0.4, 0.05, -0.02), fmt, rate_hz=50.0)
    async with PtyHost(emulator) as host:
        result = await probe_once(host.path, fmt, timeout_s=3000 * MS)
    assert result["yaw_rad"] == pytest.approx(0.4, abs=2e-3)
    assert result["heading_deg"] == pytest.approx(360.0 - math.degrees(0.4), abs=0.1)
    if fmt.startswith("xsens"):
        assert result["identity"] == {"device_id": "00500123", "firmware": "2.8.1"}


async def test_probe_of_another_format_says_so() -> None:
    async with PtyHost(CompassEmulator(FixedAttitude(), "hmr3000", rate_hz=50.0)) as host:
        with pytest.raises(RuntimeError, match="no valid xsens-mtdata2 frame"):
            await probe_once(host.path, "xsens-mtdata2", timeout_s=300 * MS)


def test_cli_probe_of_absent_device_exits_nonzero(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["probe", "compass", "--port", str(tmp_path / "none"), "--timeout", "0.2"]) == 1
    assert "cannot open" in capsys.readouterr().err


def test_cli_emulate_and_probe_json(capsys: pytest.CaptureFixture[str]) -> None:
    with emulator_process("compass", "--pty", "--format", "xsens-mtdata", "--yaw-deg", "45") as (path, _):
        assert path.startswith("/dev/pts/")
        code = main(["probe", "compass", "--port", path, "--format", "xsens-mtdata", "--json"])
    out = capsys.readouterr().out
    assert code == 0
    result = json.loads(out)
    assert result["identity"]["device_id"] == "00500123"
    assert result["yaw_rad"] == pytest.approx(math.radians(45.0), abs=1e-5)
