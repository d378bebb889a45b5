"""GP2Y0A02YK curve: datasheet points, interpolation, flags, ADC scaling, round trips."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.plc.infrared import (
    GP2Y0A02_CURVE,
    AdcConfig,
    counts_to_reading,
    distance_to_volts,
    volts_to_reading,
)


@pytest.mark.parametrize(("distance_m", "volts"), GP2Y0A02_CURVE)
def test_datasheet_points(distance_m: float, volts: float) -> None:
    r = volts_to_reading(volts)
    assert r.status == "in_range" and r.distance_m == pytest.approx(distance_m)
    assert distance_to_volts(distance_m) == pytest.approx(volts)


def test_interpolates_between_points() -> None:
    assert volts_to_reading((2.51 + 1.99) / 2).distance_m == pytest.approx(0.25)
    assert distance_to_volts(0.85) == pytest.approx((0.79 + 0.74) / 2)


def test_out_of_range_is_flagged_not_clamped() -> None:
    near = volts_to_reading(2.6)
    far = volts_to_reading(0.3)
    assert (near.status, near.distance_m, near.volts) == ("too_near", None, 2.6)
    assert (far.status, far.distance_m, far.volts) == ("too_far", None, 0.3)
    assert volts_to_reading(distance_to_volts(0.17)).status == "too_near"
    assert volts_to_reading(distance_to_volts(2.0)).status == "too_far"
    with pytest.raises(ValueError, match="not finite"):
        volts_to_reading(float("nan"))


def test_adc_scaling() -> None:
    adc = AdcConfig(bits=10, vref_v=5.0)
    assert adc.counts_to_volts(1023) == 5.0 and adc.counts_to_volts(0) == 0.0
    assert adc.volts_to_counts(2.51) == 514  # 513.55 rounds up
    with pytest.raises(ValueError, match=r"outside 0\.\.1023"):
        adc.counts_to_volts(1024)
    r = counts_to_reading(AdcConfig(12, 3.3).volts_to_counts(1.25), AdcConfig(12, 3.3))
    assert r.distance_m == pytest.approx(0.5, abs=0.002)


@given(st.floats(min_value=0.2, max_value=1.5))
def test_distance_volts_round_trip(distance_m: float) -> None:
    r = volts_to_reading(distance_to_volts(distance_m))
    assert r.status == "in_range" and r.distance_m == pytest.approx(distance_m, abs=1e-9)


@given(st.floats(min_value=0.0, max_value=5.0))
def test_every_voltage_gives_a_reading(volts: float) -> None:
    r = volts_to_reading(volts)
    assert (r.distance_m is not None) == (r.status == "in_range")
    if r.distance_m is not None:
        assert 0.2 <= r.distance_m <= 1.5
