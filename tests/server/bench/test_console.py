"""The console bench section: its figures' shape and the inputs each one names (the browser
runs are measured by ``amr-console bench --only console``; Chromium is too slow to repeat
here)."""

from __future__ import annotations

import pytest

from server.bench import console as bench


def test_percentiles_are_p50_max_and_the_count() -> None:
    assert bench._pct([3.0, 1.0, 2.0, 10.0]) == {"p50": 2.5, "max": 10.0, "runs": 4}
    assert bench._pct([7.25]) == {"p50": 7.2, "max": 7.2, "runs": 1}  # rounded to 0.1 ms


def test_every_figure_names_its_inputs(monkeypatch: pytest.MonkeyPatch) -> None:
    measured = {
        "console_page_load_to_live_map_ms_desktop": {"p50": 1.0, "max": 2.0, "runs": 3},
        "console_page_load_to_live_map_ms_phone": {"p50": 1.0, "max": 2.0, "runs": 3},
        "console_ws_bytes_per_s_one_viewer": 1,
        "console_restart_to_live_s": 1.0,
        "console_restart_server_up_s": 0.5,
    }
    monkeypatch.setattr(bench, "_measure", lambda quick: dict(measured))  # no Chromium here
    result = bench.run(quick=True)
    inputs = result.pop("console_inputs")
    assert set(inputs) == {
        "console_page_load_to_live_map_ms_*",
        "console_ws_bytes_per_s_one_viewer",
        "console_restart_*",
        "console_bench_load_avg_1min",
    }
    assert result.pop("console_bench_load_avg_1min") >= 0
    assert result == measured


def test_the_section_is_listed() -> None:
    from server.cli.bench import SECTIONS

    assert SECTIONS["console"] == "server.bench.console"
