"""``server/bench/localize.py``: the global localization figures, their counts and poses."""

from __future__ import annotations

import numpy as np

from server.bench import localize as bench
from sim.world import corridor_office_world


def test_random_starts_are_free_seeded_and_inside_the_walls() -> None:
    world = corridor_office_world()
    a = bench.random_starts(world, 20, np.random.default_rng(5))
    b = bench.random_starts(world, 20, np.random.default_rng(5))
    assert a == b and len(set(a)) == 20
    for pose in a:
        assert not world.is_occupied(pose.x_m, pose.y_m)
        assert 1.0 < pose.x_m < 25.0 and 1.0 < pose.y_m < 10.4  # inside the building


def test_quick_run_counts_every_start_once_and_localizes_none_wrongly() -> None:
    result = bench.run(quick=True, starts=6)
    for key in ("localize_global_no_guess", "localize_with_first_guess_0.5m_10deg"):
        fig = result[key]
        assert fig["starts"] == 6
        assert fig["success"] + fig["wrong"] + fig["refused"] == 6
        assert fig["wrong"] == 0, fig  # refusing is allowed; a wrong pose is not
        assert 0.0 < fig["median_ms"] <= fig["max_ms"]
    # The first guess can only help: its window is tried first, then the whole map.
    assert (
        result["localize_with_first_guess_0.5m_10deg"]["success"]
        >= result["localize_global_no_guess"]["success"]
    )
    assert result["localize_map"]["cells"] == "480x360@0.2"
