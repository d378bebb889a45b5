"""``amr-console emulate laser`` (a real subprocess) and ``amr-console probe laser``."""

from __future__ import annotations

import json
import socket
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from server.cli.main import main
from tests.util import FIXTURES, emulator_process

PROBE_KEYS = {
    "vendor",
    "product",
    "firmware",
    "protocol",
    "serial",
    "dmin_mm",
    "dmax_mm",
    "ares",
    "amin",
    "amax",
    "afrt",
    "scan_rpm",
    "scan",
}


@contextmanager
def emulator(*args: str) -> Iterator[str]:
    with emulator_process("laser", *args) as (where, _):
        yield where


def test_probe_json_against_the_pty_emulator(capsys: pytest.CaptureFixture[str]) -> None:
    with emulator("--pty", "--scip1") as where:
        assert where.startswith("/dev/pts/")
        code = main(["probe", "laser", "--port", where, "--json", "--cluster", "3"])
    out = capsys.readouterr().out
    assert code == 0
    info = json.loads(out)
    assert set(info) == PROBE_KEYS
    assert info["product"] == "SOKUIKI Sensor URG-04LX" and info["protocol"] == "SCIP 2.0"
    assert (info["dmin_mm"], info["dmax_mm"], info["ares"]) == (20, 5600, 1024)
    assert (info["amin"], info["amax"], info["afrt"], info["scan_rpm"]) == (44, 725, 384, 600)
    scan = info["scan"]
    assert set(scan) == {"timestamp_ms", "first_step", "last_step", "cluster", "ranges_mm"}
    assert (scan["first_step"], scan["last_step"], scan["cluster"]) == (44, 725, 3)
    assert len(scan["ranges_mm"]) == 228
    assert scan["ranges_mm"][113] == 4000  # steps 383..385: the box scene's front wall, 4 m ahead
    assert isinstance(scan["timestamp_ms"], int)


def test_probe_text_over_tcp_with_a_log_scene(capsys: pytest.CaptureFixture[str]) -> None:
    log = FIXTURES / "exp2_head.dat"
    with emulator("--listen", "tcp://127.0.0.1:0", "--scene", "log", str(log)) as where:
        assert where.startswith("socket://127.0.0.1:") and not where.endswith(":0")
        code = main(["probe", "laser", "--port", where, "--mode", "MD"])
    out = capsys.readouterr().out
    assert code == 0
    assert "SOKUIKI Sensor URG-04LX" in out and "682 values" in out


def test_probe_against_nothing_fails_clearly(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["probe", "laser", "--port", str(tmp_path / "ttyACM0"), "--json", "--timeout", "1"])
    captured = capsys.readouterr()
    assert code != 0 and captured.out == ""
    assert "no such device" in captured.err and "ttyACM0" in captured.err


def test_probe_against_another_device_fails_clearly(capsys: pytest.CaptureFixture[str]) -> None:
    server = socket.create_server(("127.0.0.1", 0))
    port = server.getsockname()[1]

    def chatter() -> None:
        conn, _ = server.accept()
        with conn:
            while conn.recv(4096):
                conn.sendall(b"$HCHDG,101.1,,,7.1,W*3C\r\n")  # a compass, not a laser

    thread = threading.Thread(target=chatter, daemon=True)
    thread.start()
    try:
        code = main(["probe", "laser", "--port", f"socket://127.0.0.1:{port}", "--timeout", "1.5"])
    finally:
        server.close()
    err = capsys.readouterr().err
    assert code != 0
    assert "not a URG laser" in err and f"127.0.0.1:{port}" in err


def test_emulate_rejects_a_bad_scene(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["emulate", "laser", "--pty", "--scene", "moon"]) == 2
    assert "--scene wants" in capsys.readouterr().err
