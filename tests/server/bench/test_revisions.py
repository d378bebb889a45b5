"""``server/bench/revisions.py``: overlay timings for each revision count, on stores that
really hold and paint those revisions."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from server.bench import revisions as bench


def test_store_holds_n_mixed_revisions_that_paint_the_grid(tmp_path: Path) -> None:
    store = bench._store(tmp_path, 10, np.random.default_rng(7))
    assert len(store.revisions()) == 10
    grid = np.full((bench.SIDE, bench.SIDE), -1, dtype=np.int8)
    painted = store.overlay(grid, 0.0, 0.0, bench.RES)
    assert (painted == 100).any() and (painted == 0).any()  # rectangles occupied, strokes free
    assert (grid == -1).all()  # the input grid is untouched


def test_quick_run_reports_every_count_with_its_input() -> None:
    result = bench.run(quick=True)
    for n in (10, 100):
        for what in ("tile", "grid"):
            key = f"revisions_overlay_{what}_ms_{n}"
            assert result[key] > 0
            assert result["revisions_inputs"][key].startswith(f"{n} seeded random revisions")
    assert "64x64 tile" in result["revisions_inputs"]["revisions_overlay_tile_ms_10"]
    assert "2000x2000 grid" in result["revisions_inputs"]["revisions_overlay_grid_ms_100"]


def test_quick_run_times_the_keepout_mask_with_its_input() -> None:
    result = bench.run(quick=True)
    assert result["keepout_mask_first_ms"] > 0 and result["keepout_mask_cached_ms"] > 0
    assert result["revisions_inputs"]["keepout_mask_first_ms"].startswith("20 keep-out rectangles")
