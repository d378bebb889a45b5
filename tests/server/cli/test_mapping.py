"""``amr-console replay`` and ``evaluate`` (``server/cli/mapping.py``): exit codes, the
error line format, JSON and text output (``--by-length`` too), and replay's progress
output. The replay pipeline itself is tested in ``tests/mapping/test_replay.py``."""

from __future__ import annotations

import fcntl
import io
import json
import math
import os
import select
import struct
import sys
import termios
from pathlib import Path

import pytest

from mapping.logs import ScanEvent
from mapping.trajectory import write_tum
from server.cli import mapping as cli_mapping
from server.cli.main import main
from tests.mapping.test_evaluate import TRAJECTORY, _with_long_relation, relations_text
from tests.util import FIXTURES

EXP2_HEAD = FIXTURES / "exp2_head.dat"


def test_evaluate_cli_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    tum = tmp_path / "t.tum"
    with tum.open("w") as f:
        write_tum(f, TRAJECTORY)
    rel = tmp_path / "r.relations"
    rel.write_text(relations_text() + "\n")
    assert main(["evaluate", str(tum), str(rel), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    expected = {
        "trans_abs_mean_m", "trans_abs_std_m", "trans_sq_mean_m2", "trans_sq_std_m2",
        "rot_abs_mean_deg", "rot_abs_std_deg", "rot_sq_mean_deg2", "rot_sq_std_deg2",
        "matched", "total",
    }  # fmt: skip
    assert set(out) == expected
    assert (out["matched"], out["total"]) == (3, 4)
    assert out["rot_abs_mean_deg"] == pytest.approx(10 / 3)
    assert main(["evaluate", str(tum), str(rel)]) == 0
    assert "relations matched: 3 of 4" in capsys.readouterr().out


def test_evaluate_cli_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    tum = tmp_path / "t.tum"
    tum.write_text("1.0 0 0 0 0 0 0 1\n")
    rel = tmp_path / "r.relations"
    rel.write_text("7.0 8.0 1 0 0 0 0 0\n")
    assert main(["evaluate", str(tum), str(rel), "--json"]) == 1
    assert "no relation matched" in capsys.readouterr().err
    tum.write_text("1.0 0 0\n")
    assert main(["evaluate", str(tum), str(rel)]) == 1
    assert "t.tum:1: expected 8 fields" in capsys.readouterr().err
    assert main(["evaluate", str(tmp_path / "nope.tum"), str(rel)]) == 1
    assert "nope.tum" in capsys.readouterr().err


def test_evaluate_cli_by_length(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    tum = tmp_path / "t.tum"
    with tum.open("w") as f:
        write_tum(f, TRAJECTORY)
    rel = _with_long_relation(tmp_path)
    assert main(["evaluate", str(tum), str(rel), "--json", "--by-length", "--bins", "2"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["by_length"]["by"] == "time"
    bins = doc["by_length"]["bins"]
    assert [(b["low"], b["high"], b["matched"]) for b in bins] == [(0.0, 2.0, 3), (2.0, None, 1)]
    assert bins[1]["rot_abs_mean_deg"] == pytest.approx(math.degrees(0.2))
    assert main(["evaluate", str(tum), str(rel), "--by-length", "distance", "--bins", "1.5"]) == 0
    text = capsys.readouterr().out
    assert "by length (distance):" in text
    assert "0-1.5 m:     3 relations" in text
    assert ">= 1.5 m:     1 relations" in text
    assert main(["evaluate", str(tum), str(rel), "--by-length", "--bins", "5,x"]) == 1
    assert "--bins" in capsys.readouterr().err


def test_evaluate_refuses_a_negative_tolerance(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert (
        main(["evaluate", str(tmp_path / "t.tum"), str(tmp_path / "r.relations"), "--tolerance-s", "-1"]) == 1
    )
    assert (
        capsys.readouterr().err.strip() == "amr-console evaluate: error: --tolerance-s must be >= 0, got -1.0"
    )


def test_replay_of_a_missing_log_names_it(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    missing = tmp_path / "nope.dat"
    assert main(["replay", str(missing), "--out", str(tmp_path / "out"), "--no-progress"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("amr-console replay: error: ") and "nope.dat" in err
    assert not (tmp_path / "out").exists()


def test_replay_json_summary_is_one_object(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    assert (
        main(["replay", str(EXP2_HEAD), "--out", str(out), "--no-progress", "--json", "--pose", "odometry"])
        == 0
    )
    summary = json.loads(capsys.readouterr().out)
    assert summary["scans"] == 60 and summary["pose_source"] == "odometry"
    assert summary["log_format"] == "breezyslam"
    assert (out / "map.yaml").is_file() and (out / "trajectory.tum").is_file()


def test_replay_text_summary_and_progress_on_stderr(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["replay", str(EXP2_HEAD), "--out", str(tmp_path / "out"), "--pose", "odometry"]) == 0
    captured = capsys.readouterr()
    assert "60" in captured.out and "{" not in captured.out.splitlines()[0]
    assert "scan" in captured.err  # the tqdm bar counts scans on stderr, never on stdout


# --- replay progress: a bar on a terminal, a few whole lines otherwise -----------------


def _scans(n: int) -> list[object]:
    # Only the type matters to the progress wrapper; other events pass through uncounted.
    return [object.__new__(ScanEvent) if i % 2 == 0 else "odometry" for i in range(2 * n)]


def test_replay_to_a_file_writes_a_few_whole_lines(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # capsys' stderr is not a terminal, like a log file under systemd or a CI job.
    assert main(["replay", str(EXP2_HEAD), "--out", str(tmp_path / "run")]) == 0
    err = capsys.readouterr().err
    assert "\r" not in err
    lines = err.splitlines()
    assert 1 <= len(lines) <= 11
    assert lines[-1] == "replay: 60/60 scans (100 %)"


def test_quiet_progress_passes_every_event_and_reports_in_tenths() -> None:
    events = _scans(13631)
    out = io.StringIO()
    assert list(cli_mapping._quiet_progress(iter(events), 13631, out)) == events
    lines = out.getvalue().splitlines()
    assert len(lines) == 10
    assert lines[0] == "replay: 1364/13631 scans (10 %)"
    assert lines[-1] == "replay: 13631/13631 scans (100 %)"


def test_quiet_progress_without_a_count_or_cut_short() -> None:
    out = io.StringIO()
    list(cli_mapping._quiet_progress(iter(_scans(12000)), None, out))
    lines = out.getvalue().splitlines()
    assert lines == ["replay: 5000 scans", "replay: 10000 scans", "replay: 12000 scans done"]
    out = io.StringIO()
    list(cli_mapping._quiet_progress(iter(_scans(50)), 100, out))
    assert out.getvalue().splitlines()[-1] == "replay: 50 scans done"


def test_on_a_terminal_the_bar_is_redrawn(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    master, slave = os.openpty()
    # A terminal of 80 columns (a fresh pty has 0, which leaves tqdm no room to draw).
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 80, 0, 0))
    try:
        with os.fdopen(slave, "w", closefd=False) as tty:
            monkeypatch.setattr(sys, "stderr", tty)
            events = _scans(60)
            assert list(cli_mapping._progress(iter(events), 60)) == events
            tty.flush()
        # The pty hands the output over in pieces: read until nothing more is waiting.
        chunks = []
        while select.select([master], [], [], 1.0)[0]:
            chunk = os.read(master, 65536)
            if not chunk:
                break
            chunks.append(chunk)
            if b"60/60" in b"".join(chunks):
                break
        data = b"".join(chunks).decode()
    finally:
        os.close(master)
        os.close(slave)
    assert "\r" in data and "60/60" in data
