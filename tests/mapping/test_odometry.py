"""Encoder odometry: wrap-safe counts, slip, dS/dtheta, dead reckoning."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mapping.kinematics import KinematicsConfig
from mapping.odometry import EncoderOdometry, count_delta, odometry_increment, track_distances
from mapping.types import EncoderSample

MINES = KinematicsConfig(wheel_radius_m=0.077, encoder_ticks_per_rev=2000, tread_m=0.33)


@settings(deadline=None)
@given(start=st.integers(0, 2**32 - 1), delta=st.integers(-(2**31), 2**31 - 1))
def test_count_delta_survives_the_32_bit_wrap(start: int, delta: int) -> None:
    current = (start + delta) % 2**32
    assert count_delta(start, current) == delta
    # Signed readings of the same counter give the same difference.
    signed = current - 2**32 if current >= 2**31 else current
    assert count_delta(start, signed) == delta


def test_count_delta_examples() -> None:
    assert count_delta(2**32 - 5, 3) == 8
    assert count_delta(3, 2**32 - 5) == -8
    assert count_delta(0xFFFF, 0x0002, bits=16) == 3


def test_track_distances_with_slip() -> None:
    cfg = KinematicsConfig(wheel_radius_m=0.1, encoder_ticks_per_rev=1000, slip_left=0.25, slip_right=0.0)
    s_left, s_right = track_distances(1000, 1000, cfg)
    assert s_right == pytest.approx(2 * math.pi * 0.1)
    assert s_left == pytest.approx(0.75 * 2 * math.pi * 0.1)


def test_mines_robot_figures() -> None:
    # BreezySLAM README: 0.2419 mm per tick; turn (dQ2 - dQ1) * 0.2419 mm / 330 mm.
    ds, dth = odometry_increment(1000, 1000, MINES)
    assert ds == pytest.approx(0.24190263, rel=1e-6)
    assert dth == 0.0
    ds, dth = odometry_increment(-500, 500, MINES)
    assert ds == pytest.approx(0.0)
    assert dth == pytest.approx(1000 * 2 * math.pi * 0.077 / 2000 / 0.33)


def test_count_signs_flip_a_reversed_encoder() -> None:
    cfg = KinematicsConfig(left_count_sign=-1)
    assert track_distances(-100, 100, cfg)[0] == pytest.approx(track_distances(100, 100, cfg)[1])


def test_dead_reckoning_a_full_circle_returns_home_across_a_wrap() -> None:
    odo = EncoderOdometry(MINES)
    # Spin in place through 2*pi in 100 periods, starting just below the counter wrap.
    per_rad = 0.33 / (2 * 2 * math.pi * 0.077 / 2000)
    ticks = round(2 * math.pi * per_rad)
    left, right = 2**32 - 1000, 2**32 - 1000
    assert odo.update(EncoderSample(0, left, right)) is None
    for i in range(1, 101):
        step_r = ticks * i // 100 - ticks * (i - 1) // 100
        step_l = -step_r
        left = (left + step_l) % 2**32
        right = (right + step_r) % 2**32
        step = odo.update(EncoderSample(i * 10_000_000, left, right))
        assert step is not None and step.dt_ns == 10_000_000
    assert odo.pose.x_m == pytest.approx(0.0, abs=1e-9)
    assert abs(math.remainder(odo.pose.theta_rad, 2 * math.pi)) < 1e-3
    # Then drive 1 m straight.
    n = round(1.0 / MINES.metres_per_tick)
    odo.update(EncoderSample(2_000_000_000, (left + n) % 2**32, (right + n) % 2**32))
    assert math.hypot(odo.pose.x_m, odo.pose.y_m) == pytest.approx(1.0, abs=1e-3)
