"""Exploration progress: the explored-area curve, its bounded length and its message."""

from __future__ import annotations

import pytest

from server.control.explore_progress import NS, ExploreProgress
from server.stream import protocol as p


def test_samples_once_a_period_while_exploring_and_keeps_the_curve_after() -> None:
    ep = ExploreProgress(period_s=1.0)
    assert not ep.update(0, False, 5.0)  # not exploring: nothing starts
    assert ep.update(10 * NS, True, 2.0)  # start: first sample at t = 0
    assert not ep.update(10 * NS + NS // 2, True, 2.5)  # within the period
    assert ep.update(11 * NS, True, 3.0)
    assert ep.update(12 * NS, True, None)  # no new measurement: the last one holds
    assert ep.update(12 * NS + NS // 4, False, 4.0)  # the end: a last sample, inactive
    msg = ep.message()
    assert msg == p.ExploreProgress(False, 2.2, 4.0, ((0.0, 2.0), (1.0, 3.0), (2.0, 3.0), (2.2, 4.0)))
    assert not ep.update(13 * NS, False, 9.0)  # stays as it was until the next exploration
    assert ep.update(20 * NS, True, 1.0)
    assert ep.message().samples == ((0.0, 1.0),) and ep.message().active


def test_a_long_mission_is_thinned_to_max_samples_keeping_first_and_newest() -> None:
    ep = ExploreProgress(max_samples=10, period_s=1.0)
    for s in range(200):
        ep.update(s * NS, True, float(s))
    samples = ep.message().samples
    assert 5 <= len(samples) <= 10
    assert samples[0] == (0.0, 0.0) and samples[-1][0] >= 190.0
    times = [t for t, _ in samples]
    assert times == sorted(times)
    assert p.encode_json(ep.message()).startswith('{"type":"ExploreProgress","active":true')


def test_bad_settings_are_refused() -> None:
    with pytest.raises(ValueError, match="max_samples"):
        ExploreProgress(max_samples=2)
