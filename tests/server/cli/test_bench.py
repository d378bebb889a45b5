"""``amr-console bench`` (``server/cli/bench.py``): sections print their figures with their
inputs; a section that cannot run is reported and makes the command fail."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from server.cli import bench
from server.cli.main import main


def test_json_output_merges_the_section_with_its_inputs(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "--json", "--quick", "--only", "revisions"]) == 0
    captured = capsys.readouterr()
    result = json.loads(captured.out)
    assert result["revisions_overlay_tile_ms_10"] > 0
    assert set(result["revisions_inputs"]) == {k for k in result if k != "revisions_inputs"}
    assert "[bench] revisions ..." in captured.err


def test_text_output_prints_one_line_per_figure(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "--quick", "--only", "revisions"]) == 0
    lines = capsys.readouterr().out.splitlines()
    keys = [line.split(": ", 1)[0] for line in lines]
    assert "revisions_overlay_grid_ms_100" in keys and keys[-1] == "revisions_inputs"
    assert json.loads(lines[-1].split(": ", 1)[1])["revisions_overlay_grid_ms_100"].startswith("100 seeded")


def test_missing_shared_data_fails_the_section_with_the_reason(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv("AMR_SHARED_DATA", str(tmp_path))
    assert main(["bench", "--json", "--quick", "--only", "mapping"]) == bench.EXIT_SECTION_FAILED
    captured = capsys.readouterr()
    assert json.loads(captured.out) == {}
    assert f"section mapping cannot run: breezyslam-mines/exp2.dat not found in {tmp_path}" in captured.err
    assert "1 section(s) could not run: mapping" in captured.err


def test_a_section_module_that_does_not_import_is_an_error_and_the_others_still_run(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(
        bench, "SECTIONS", {"gone": "server.bench.no_such_section", "revisions": "server.bench.revisions"}
    )
    assert main(["bench", "--json", "--quick"]) == bench.EXIT_SECTION_FAILED
    captured = capsys.readouterr()
    assert "revisions_inputs" in json.loads(captured.out)
    assert "section gone cannot run: No module named 'server.bench.no_such_section'" in captured.err
