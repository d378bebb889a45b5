"""Compass filter across the wrap, spike rejection, lambda fusion."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mapping.fusion import CompassFilter, FusionConfig, HeadingFusion, fuse_heading_change
from mapping.types import CompassSample, wrap_angle

MS_NS = 1_000_000


def sample(t_ms: int, yaw: float, pitch: float = 0.0, roll: float = 0.0) -> CompassSample:
    return CompassSample(t_ms * MS_NS, yaw, pitch, roll)


def test_lambda_mix() -> None:
    assert fuse_heading_change(0.2, 0.1, 0.5) == pytest.approx(0.15)
    assert fuse_heading_change(0.2, 0.1, 1.0) == pytest.approx(0.2)
    assert fuse_heading_change(0.2, 0.1, 0.0) == pytest.approx(0.1)


def test_filter_is_continuous_across_the_wrap() -> None:
    f = CompassFilter(FusionConfig(smoothing=1.0))
    yaw = math.pi - 0.05
    f.update(sample(0, yaw))
    start = f.unwrapped_yaw_rad
    for i in range(1, 11):
        yaw = wrap_angle(yaw + 0.02)  # crosses +pi -> -pi
        assert f.update(sample(100 * i, yaw))
    assert start is not None and f.unwrapped_yaw_rad is not None
    assert f.unwrapped_yaw_rad - start == pytest.approx(0.2)
    assert f.attitude is not None
    assert f.attitude.yaw_rad == pytest.approx(wrap_angle(math.pi - 0.05 + 0.2))


@settings(deadline=None)
@given(base=st.floats(-math.pi, math.pi), noise=st.lists(st.floats(-0.05, 0.05), min_size=5, max_size=30))
def test_smoothed_estimate_stays_near_a_noisy_heading_at_the_wrap(base: float, noise: list[float]) -> None:
    f = CompassFilter(FusionConfig(smoothing=0.3))
    for i, n in enumerate(noise):
        f.update(sample(80 * i, wrap_angle(base + n)))
    assert f.attitude is not None
    assert abs(wrap_angle(f.attitude.yaw_rad - base)) <= 0.05 + 1e-9


def test_spike_is_rejected_and_a_persistent_jump_is_accepted() -> None:
    cfg = FusionConfig(smoothing=1.0, spike_threshold_rad=0.3, max_yaw_rate_radps=1.0, max_rejects=3)
    f = CompassFilter(cfg)
    assert f.update(sample(0, 0.0))
    assert not f.update(sample(100, 2.0))  # 2 rad in 0.1 s: a spike
    assert f.attitude is not None and f.attitude.yaw_rad == pytest.approx(0.0)
    assert f.update(sample(200, 0.05))
    # A change that persists is real after max_rejects readings.
    assert not f.update(sample(300, 2.5))
    assert not f.update(sample(320, 2.5))
    assert f.update(sample(340, 2.5))
    assert f.attitude.yaw_rad == pytest.approx(2.5)
    assert f.rejected == 4


def test_non_finite_readings_are_rejected() -> None:
    f = CompassFilter(FusionConfig())
    assert not f.update(sample(0, math.nan))
    assert f.attitude is None


def test_pitch_and_roll_pass_through_unfiltered() -> None:
    f = CompassFilter(FusionConfig(smoothing=0.1))
    f.update(sample(0, 0.0, 0.1, -0.2))
    f.update(sample(100, 0.0, 0.4, 0.3))
    assert f.attitude is not None
    assert (f.attitude.pitch_rad, f.attitude.roll_rad) == (0.4, 0.3)


def test_heading_fusion_mixes_compass_and_encoder_changes_across_the_wrap() -> None:
    fusion = HeadingFusion(FusionConfig(compass_weight=0.75, smoothing=1.0))
    fusion.on_compass(sample(0, math.pi - 0.1))
    assert fusion.fuse(0.0, 0) == 0.0  # first step: no compass change yet
    fusion.on_compass(sample(100, -math.pi + 0.1))  # turned +0.2 across the wrap
    assert fusion.fuse(0.4, 100 * MS_NS) == pytest.approx(0.75 * 0.2 + 0.25 * 0.4)


def test_heading_fusion_falls_back_to_encoders_without_a_fresh_compass() -> None:
    fusion = HeadingFusion(FusionConfig(compass_weight=0.5, compass_timeout_s=0.5))
    assert fusion.fuse(0.3, 0) == 0.3
    fusion.on_compass(sample(0, 0.0))
    fusion.fuse(0.0, 0)
    assert fusion.fuse(0.3, 2000 * MS_NS) == 0.3  # compass reading is 2 s old


@pytest.mark.parametrize(
    ("kwargs", "key"),
    [
        ({"compass_weight": 1.5}, "compass_weight"),
        ({"smoothing": 0.0}, "smoothing"),
        ({"max_rejects": 0}, "max_rejects"),
    ],
)
def test_check_names_the_field(kwargs: dict[str, float], key: str) -> None:
    with pytest.raises(ValueError, match=key):
        FusionConfig(**kwargs).check()  # type: ignore[arg-type]


def test_a_reacquired_compass_reference_is_not_fused_as_a_turn() -> None:
    cfg = FusionConfig(compass_weight=0.5, smoothing=1.0, max_rejects=2)
    fusion = HeadingFusion(cfg)
    fusion.on_compass(sample(0, 1.5))  # a bad first reading
    fusion.fuse(0.0, 0)
    fusion.on_compass(sample(100, 0.0))
    fusion.on_compass(sample(200, 0.0))  # second rejection: the filter jumps to 0
    assert fusion.filter.jumps == 1
    assert fusion.fuse(0.1, 200 * MS_NS) == 0.1  # encoders only over the jump
    fusion.on_compass(sample(300, 0.2))
    assert fusion.fuse(0.1, 300 * MS_NS) == pytest.approx(0.5 * 0.2 + 0.5 * 0.1)
