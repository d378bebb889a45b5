"""The numba kernels against plain numpy."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from mapping.planning import kernels
from mapping.planning.costmap import _disc_offsets


@settings(max_examples=30, deadline=None)
@given(
    cost=arrays(
        np.float32, st.tuples(st.integers(1, 13), st.integers(1, 13)), elements=st.floats(1, 9, width=32)
    ),
    k=st.integers(1, 5),
)
def test_block_min(cost: np.ndarray, k: int) -> None:
    cost = cost.copy()
    cost[::3, ::2] = np.inf
    out = kernels.block_min(cost, k)
    h, w = cost.shape
    assert out.shape == (-(-h // k), -(-w // k))
    for r in range(out.shape[0]):
        for c in range(out.shape[1]):
            assert out[r, c] == cost[r * k : (r + 1) * k, c * k : (c + 1) * k].min()


@settings(max_examples=30, deadline=None)
@given(
    obstacle=arrays(np.bool_, st.tuples(st.integers(1, 16), st.integers(1, 16))),
    radius=st.floats(0.5, 6.0),
)
def test_inflate_distance_is_the_exact_capped_distance(obstacle: np.ndarray, radius: float) -> None:
    out = np.full(obstacle.shape, np.inf)
    kernels.inflate_distance(obstacle, *_disc_offsets(radius), out)
    rr, cc = np.mgrid[0 : obstacle.shape[0], 0 : obstacle.shape[1]]
    d = np.full(obstacle.shape, np.inf)
    for r, c in zip(*np.nonzero(obstacle), strict=True):
        d = np.minimum(d, np.hypot(rr - r, cc - c))
    d[d > radius] = np.inf
    assert np.array_equal(out, d)


def test_grid_search_band_confines_the_search() -> None:
    cost = np.ones((5, 9), dtype=np.float32)
    g = np.empty(cost.size)
    parent = np.empty(cost.size, dtype=np.int32)
    band = np.zeros((5, 9), dtype=np.uint8)
    band[2, :] = 1
    kernels.grid_search(cost, 2 * 9 + 0, -1, g, parent, band, np.inf)
    reached = np.isfinite(g).reshape(5, 9)
    assert np.array_equal(reached, band.astype(bool))
    assert g[2 * 9 + 8] == 8.0
    assert kernels.grid_search(cost, 0, -1, g, parent, np.ones((1, 1), dtype=np.uint8), np.inf) == 45
    assert np.isfinite(g).all() and parent[0] == -1


def test_grid_search_stops_at_the_cost_cap() -> None:
    cost = np.ones((1, 20), dtype=np.float32)
    g = np.empty(cost.size)
    parent = np.empty(cost.size, dtype=np.int32)
    expanded = kernels.grid_search(cost, 0, -1, g, parent, np.ones((1, 1), dtype=np.uint8), 5.5)
    assert expanded == -6  # cells 0..5 settled, then the cap
    assert np.isfinite(g[:7]).all() and np.isinf(g[7:]).all()
