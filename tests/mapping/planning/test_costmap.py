"""Costmap layers and inflation geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mapping.grid import OccupancyGrid
from mapping.planning import costmap as cmod
from mapping.planning.costmap import CostmapConfig, build_costmap, costmap_of_grid
from mapping.planning.keepout import KeepoutMask

RES = 0.1


def free_grid(h: int = 30, w: int = 40) -> np.ndarray:
    return np.zeros((h, w), dtype=np.int8)


def test_footprint_radii_of_the_seed_robot() -> None:
    cfg = CostmapConfig()
    assert cfg.inscribed_radius_m == 0.25
    assert cfg.circumscribed_radius_m == pytest.approx(math.hypot(0.5, 0.25))
    assert cfg.lethal_radius_m == pytest.approx(0.30)
    assert cfg.inflation_radius_m == pytest.approx(math.hypot(0.5, 0.25) + 0.05)


@settings(max_examples=40, deadline=None)
@given(
    cells=st.lists(st.tuples(st.integers(0, 19), st.integers(0, 24)), min_size=1, max_size=6),
    length=st.floats(0.4, 1.2),
    aspect=st.floats(0.3, 1.0),
    padding=st.floats(0.0, 0.1),
)
def test_inflation_geometry_matches_brute_force(
    cells: list[tuple[int, int]], length: float, aspect: float, padding: float
) -> None:
    cfg = CostmapConfig(length_m=length, width_m=length * aspect, padding_m=padding)
    occ = free_grid(20, 25)
    for r, c in cells:
        occ[r, c] = 100
    cm = build_costmap(occ, RES, 0.0, 0.0, cfg)
    rr, cc = np.mgrid[0:20, 0:25]
    d = np.full((20, 25), np.inf)
    for r, c in cells:
        d = np.minimum(d, np.hypot(rr - r, cc - c) * RES)
    obstacle = d == 0
    lethal = (d <= cfg.lethal_radius_m + 1e-9) & ~obstacle
    gradient = (d > cfg.lethal_radius_m + 1e-9) & (d <= cfg.inflation_radius_m + 1e-9)
    far = d > cfg.inflation_radius_m + 1e-9
    assert (cm.layer[obstacle] == cmod.OBSTACLE).all()
    assert (cm.layer[lethal] == cmod.LETHAL).all() and np.isinf(cm.cost[lethal]).all()
    assert (cm.layer[gradient] == cmod.INFLATED).all()
    assert (cm.cost[gradient] > 1.0).all() and np.isfinite(cm.cost[gradient]).all()
    assert (cm.layer[far] == cmod.FREE).all() and (cm.cost[far] == 1.0).all()
    # The gradient falls with the distance to the nearest obstacle.
    dg, cg = d[gradient], cm.cost[gradient]
    order = np.argsort(dg)
    assert (np.diff(cg[order]) <= 1e-5).all()


def test_unknown_forbidden_or_allowed_at_a_cost() -> None:
    occ = free_grid()
    occ[:, 20:] = -1
    forbidden = build_costmap(occ, RES, 0, 0, CostmapConfig(unknown="forbidden"))
    costly = build_costmap(occ, RES, 0, 0, CostmapConfig(unknown="cost", unknown_cost=4.0))
    assert np.isinf(forbidden.cost[:, 20:]).all()
    assert (forbidden.layer[:, 20:] == cmod.UNKNOWN).all()
    assert (costly.cost[:, 20:] == 4.0).all()
    assert (costly.cost[:, :20] == 1.0).all()
    assert costly.unknown[:, 20:].all() and not costly.unknown[:, :20].any()
    assert costly.free[:, :20].all() and not costly.free[:, 20:].any()


def test_latest_scan_is_an_obstacle_before_the_grid_has_it() -> None:
    occ = free_grid()
    cm = build_costmap(occ, RES, -1.0, -1.0, scan_xy=[[0.55, 0.25], [99.0, 99.0]])
    col, row = 15, 12  # (0.55 + 1) / 0.1, (0.25 + 1) / 0.1
    assert cm.layer[row, col] == cmod.SCAN and np.isinf(cm.cost[row, col])
    assert cm.layer[row, col + 2] == cmod.LETHAL  # inflated like any obstacle
    assert cm.layer_name(col, row) == "an obstacle (latest scan)"


def test_keepout_wins_over_every_other_layer() -> None:
    occ = free_grid()
    occ[5, 5] = 100
    ko = np.zeros_like(occ, dtype=bool)
    ko[4:7, 4:12] = True
    cm = build_costmap(occ, RES, 0, 0, keepout=ko)
    assert (cm.layer[ko] == cmod.KEEPOUT).all() and np.isinf(cm.cost[ko]).all()
    with pytest.raises(ValueError, match="keepout shape"):
        build_costmap(occ, RES, 0, 0, keepout=ko[:, :3])


def test_keepouts_are_inflated_like_obstacles_unless_configured_off() -> None:
    occ = free_grid()
    ko = np.zeros_like(occ, dtype=bool)
    ko[:, 10] = True  # a keep-out column at x = 1.0..1.1 m
    cm = build_costmap(occ, RES, 0, 0, keepout=ko)
    # Lethal radius 0.30 m: columns 7..9 and 11..13 are lethal, 14 is only costlier.
    assert (cm.layer[:, 7:10] == cmod.LETHAL).all() and (cm.layer[:, 11:14] == cmod.LETHAL).all()
    assert cm.layer[0, 14] == cmod.INFLATED and np.isfinite(cm.cost[0, 14])
    bare = build_costmap(occ, RES, 0, 0, CostmapConfig(keepout_inflated=False), keepout=ko)
    assert (bare.layer[:, 10] == cmod.KEEPOUT).all()
    assert (bare.layer[:, 9] == cmod.FREE).all() and (bare.cost[:, 9] == 1.0).all()


def test_costmap_of_grid_resamples_a_stored_keepout_and_keeps_the_version() -> None:
    occ = free_grid(20, 20)
    grid = OccupancyGrid.from_occupancy(occ, 0.1, -1.0, -1.0)
    grid.version = 7
    mask = KeepoutMask(np.zeros((10, 10), dtype=bool), 0.2, -1.0, -1.0)
    mask.paint_rect(-0.6, -0.6, -0.2, -0.2)  # cells of the 0.2 m mask with centres inside
    cm = costmap_of_grid(grid, keepout=mask)
    assert cm.version == 7
    keep = cm.layer == cmod.KEEPOUT
    ys, xs = np.nonzero(keep)
    # Mask cells 2..3 (x in [-0.6, -0.2)) -> grid cells 4..7 at 0.1 m.
    assert (xs.min(), xs.max(), ys.min(), ys.max()) == (4, 7, 4, 7)
    # Mapping the keep-out area as free does not remove it: the layer is separate.
    assert (grid.occupancy()[keep] == 3).all()


@pytest.mark.parametrize(
    ("kwargs", "key"),
    [
        ({"length_m": 0.0}, "length_m"),
        ({"width_m": 2.0}, "width_m"),
        ({"padding_m": -1.0}, "padding_m"),
        ({"unknown": "maybe"}, "unknown"),
        ({"unknown_cost": 0.5}, "unknown_cost"),
        ({"free_threshold": 70}, "free_threshold"),
    ],
)
def test_config_errors_name_the_field(kwargs: dict[str, object], key: str) -> None:
    with pytest.raises(ValueError, match=key):
        CostmapConfig(**kwargs)  # type: ignore[arg-type]


def test_bad_occupancy_shape_is_refused() -> None:
    with pytest.raises(ValueError, match="2-D"):
        build_costmap(np.zeros(5, dtype=np.int8), RES, 0, 0)
