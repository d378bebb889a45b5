"""Benchmark of the map revisions overlay (``run(quick) -> dict``, a bench section).

The overlay runs on every streamed tile and every download, so its cost is what matters:
a 64x64 tile (what the map stream pays per changed tile per scan) and a whole 2000x2000
grid (100 m at 5 cm, a download), with 10 and 1000 revisions of mixed shapes scattered
over the map.
"""

from __future__ import annotations

import json
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from server.bench.inputs import with_inputs
from server.maps.revision_shapes import CellValue, Shape, make_rect, make_stroke
from server.maps.revisions import FILE_FORMAT, Revision, RevisionStore, revision_to_json

RES = 0.05
SIDE = 2000
KEEPOUTS = 20


def _store(folder: Path, n: int, rng: np.random.Generator) -> RevisionStore:
    """A store holding ``n`` revisions, written as one file (committing one by one would
    time the JSON rewrites, not the overlay)."""
    revisions = []
    for i in range(n):
        x, y = (float(v) for v in rng.uniform(0.0, SIDE * RES, 2))
        shape: Shape
        if i % 2:
            w, h = (float(v) for v in rng.uniform(0.1, 2.0, 2))
            shape = make_rect(x, y, x + w, y + h, CellValue.OCCUPIED)
        else:
            steps = np.cumsum(rng.normal(0.0, 0.1, (20, 2)), axis=0)
            shape = make_stroke([(x + dx, y + dy) for dx, dy in steps.tolist()], 0.15, CellValue.FREE)
        revisions.append(revision_to_json(Revision(i + 1, "bench", i, (shape,))))
    path = folder / f"revisions-{n}.json"
    path.write_text(json.dumps({"format": FILE_FORMAT, "version": n, "revisions": revisions}))
    return RevisionStore(path)


def _median_ms(fn: Any, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        fn()
        times.append((time.perf_counter_ns() - t0) / 1e6)
    return statistics.median(times)


def run(quick: bool) -> dict[str, Any]:
    """Median ms per overlay for a tile and the whole grid, with 10 and 1000 revisions."""
    rng = np.random.default_rng(7)
    grid = np.full((SIDE, SIDE), -1, dtype=np.int8)
    tile = grid[:64, :64]
    out: dict[str, Any] = {}
    inputs: dict[str, str] = {}
    counts = (10, 100) if quick else (10, 1000)
    tile_repeats, grid_repeats = (20, 2) if quick else (200, 5)
    with tempfile.TemporaryDirectory() as tmp:
        for n in counts:
            store = _store(Path(tmp), n, rng)
            store.overlay(tile, 0.0, 0.0, RES)  # build the cached paint list
            tile_ms = _median_ms(
                lambda s=store: s.overlay_region(tile, 960, 960, 0.0, 0.0, RES), tile_repeats
            )
            out[f"revisions_overlay_tile_ms_{n}"] = round(tile_ms, 4)
            grid_ms = _median_ms(lambda s=store: s.overlay(grid, 0.0, 0.0, RES), grid_repeats)
            out[f"revisions_overlay_grid_ms_{n}"] = round(grid_ms, 2)
        # The keep-out mask the planner's thread asks for every costmap period: painted once
        # per geometry or change, then the cached layer compared into a bool mask.
        store = _store(Path(tmp), counts[-1], rng)
        for i in range(KEEPOUTS):
            x, y = (float(v) for v in rng.uniform(0.0, SIDE * RES - 5.0, 2))
            store.commit("bench", [make_rect(x, y, x + 4.0, y + 2.5, CellValue.KEEPOUT)], note=f"zone {i}")
        geometry = (0.0, 0.0, RES, SIDE, SIDE)
        out["keepout_mask_first_ms"] = round(_median_ms(lambda: store.keepout_cells(geometry), 1), 2)
        cached_ms = _median_ms(lambda: store.keepout_cells(geometry), grid_repeats)
        out["keepout_mask_cached_ms"] = round(cached_ms, 2)
    shapes = "seeded random revisions (numpy default_rng(7)), half rectangles, half 20-point strokes"
    for n in counts:
        inputs[f"revisions_overlay_tile_ms_{n}"] = (
            f"{n} {shapes}; the 64x64 tile at cell (960, 960) of a {SIDE}x{SIDE} grid at {RES} m, "
            f"median of {tile_repeats}"
        )
        inputs[f"revisions_overlay_grid_ms_{n}"] = (
            f"{n} {shapes}; the whole {SIDE}x{SIDE} grid at {RES} m, median of {grid_repeats}"
        )
    inputs["keepout_mask_first_ms"] = (
        f"{KEEPOUTS} keep-out rectangles 4 m x 2.5 m over {counts[-1]} map revisions; "
        f"RevisionStore.keepout_cells of the {SIDE}x{SIDE} grid at {RES} m, the first call (paints the layer)"
    )
    inputs["keepout_mask_cached_ms"] = (
        f"the same, later calls (the planner's every costmap period), median of {grid_repeats}"
    )
    return with_inputs("revisions", out, inputs)
