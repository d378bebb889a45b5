"""``amr-console sim-eval`` (``server/cli/sim.py``): JSON and text reports, argument checks.
The evaluation itself is tested in ``tests/sim/test_evaluate.py``."""

from __future__ import annotations

import json
import math

import pytest

from server.cli.main import main


def test_cli_prints_one_json_object(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim-eval", "--json", "--duration", "6", "--seed", "2"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert {"encoders", "encoders+compass"} <= set(out["ate_m"])
    assert all(isinstance(v, float) and math.isfinite(v) for v in out["ate_m"].values())
    assert 0.0 <= out["map"]["precision"] <= 1.0
    assert 0.0 <= out["map"]["recall"] <= 1.0
    assert out["seed"] == 2
    assert out["sim_s"] == pytest.approx(6.0)


def test_cli_rejects_bad_arguments(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim-eval", "--duration", "0"]) == 2
    assert "--duration" in capsys.readouterr().err


def test_text_report_names_every_pose_source_and_the_map(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim-eval", "--duration", "4", "--seed", "1", "--pose", "odometry"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("route:        cut short after 4.0 s simulated")
    assert "seed 1" in lines[1]
    ate = [line.split(":")[0] for line in lines if line.startswith("ATE ")]
    assert ate == ["ATE encoders", "ATE encoders+compass", "ATE scanmatch"]
    assert any(line.startswith("map (encoders): precision ") for line in lines)
    assert lines[-1].startswith("speed:") and "x real time" in lines[-1]


def test_negative_duration_is_refused_too(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim-eval", "--duration", "-3"]) == 2
    assert capsys.readouterr().err.strip() == "sim-eval: --duration must be positive"


def test_format_of_missing_values() -> None:
    from server.cli.sim import _fmt

    assert _fmt(math.nan) == "n/a" and _fmt(0.12345) == "0.123"
