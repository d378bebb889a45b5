"""``amr-console replay`` and ``evaluate`` (``server/cli/mapping.py``): exit codes, the
error line format, JSON and text output. The replay pipeline itself is tested in
``tests/mapping/test_replay.py``."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from server.cli.main import main
from tests.util import FIXTURES

EXP2_HEAD = FIXTURES / "exp2_head.dat"


""" + open('/tmp/ev.py').read() + """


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
