"""Arc model and tracked kinematics (seed paper 2.1-2.2)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mapping.kinematics import KinematicsConfig, arc_step, body_velocity, slip_rate
from mapping.types import Pose2D

angles = st.floats(-math.pi, math.pi, allow_nan=False)


def fine_integration(pose: Pose2D, ds: float, dtheta: float, steps: int = 20_000) -> Pose2D:
    """Euler integration of constant-curvature motion in many tiny steps."""
    x, y, th = pose.x_m, pose.y_m, pose.theta_rad
    for _ in range(steps):
        x += ds / steps * math.cos(th + 0.5 * dtheta / steps)
        y += ds / steps * math.sin(th + 0.5 * dtheta / steps)
        th += dtheta / steps
    return Pose2D(x, y, th)


@pytest.mark.parametrize(
    ("ds", "dtheta"), [(1.0, 0.5), (0.3, -1.2), (-0.7, 0.9), (2.0, 3.0), (0.0, 1.0), (1.0, 1e-9)]
)
def test_arc_model_matches_fine_step_integration(ds: float, dtheta: float) -> None:
    start = Pose2D(1.5, -2.0, 2.8)
    got = arc_step(start, ds, dtheta)
    want = fine_integration(start, ds, dtheta)
    assert got.x_m == pytest.approx(want.x_m, abs=1e-7)
    assert got.y_m == pytest.approx(want.y_m, abs=1e-7)
    assert math.isclose(math.remainder(got.theta_rad - want.theta_rad, 2 * math.pi), 0.0, abs_tol=1e-9)


def test_arc_model_matches_the_papers_closed_form() -> None:
    start = Pose2D(0.2, 0.1, 0.7)
    ds, dth = 0.8, 0.4
    r = ds / dth
    got = arc_step(start, ds, dth)
    assert got.x_m == pytest.approx(0.2 + r * (math.sin(0.7 + dth) - math.sin(0.7)), abs=1e-12)
    assert got.y_m == pytest.approx(0.1 - r * (math.cos(0.7 + dth) - math.cos(0.7)), abs=1e-12)
    assert got.theta_rad == pytest.approx(1.1)


@settings(deadline=None)
@given(theta=angles, ds=st.floats(-5, 5), tiny=st.floats(-1e-7, 1e-7))
def test_straight_line_limit_is_continuous(theta: float, ds: float, tiny: float) -> None:
    start = Pose2D(0.0, 0.0, theta)
    straight = arc_step(start, ds, 0.0)
    assert straight.x_m == pytest.approx(ds * math.cos(theta), abs=1e-12)
    assert straight.y_m == pytest.approx(ds * math.sin(theta), abs=1e-12)
    nearly = arc_step(start, ds, tiny)
    assert nearly.x_m == pytest.approx(straight.x_m, abs=1e-6)
    assert nearly.y_m == pytest.approx(straight.y_m, abs=1e-6)


def test_heading_wraps_into_minus_pi_pi() -> None:
    got = arc_step(Pose2D(0, 0, 3.0), 0.0, 0.5)
    assert -math.pi <= got.theta_rad < math.pi
    assert got.theta_rad == pytest.approx(3.5 - 2 * math.pi)


def test_slip_rate_and_body_velocity() -> None:
    assert slip_rate(0.5, 0.4) == pytest.approx(0.2)
    assert slip_rate(0.0, 0.1) == 0.0
    cfg = KinematicsConfig(tread_m=0.4, slip_left=0.2, slip_right=0.0)
    v, omega = body_velocity(0.5, 0.5, cfg)
    # The left track only makes 0.4 m/s: slower on average and turning left.
    assert v == pytest.approx(0.45)
    assert omega == pytest.approx((0.5 - 0.4) / 0.4)
    assert body_velocity(0.3, 0.3, KinematicsConfig()) == pytest.approx((0.3, 0.0))


def test_effective_tread_defaults_to_body_minus_track_width() -> None:
    assert KinematicsConfig(body_width_m=0.5, track_width_m=0.1).effective_tread_m == pytest.approx(0.4)
    assert KinematicsConfig(tread_m=0.33).effective_tread_m == pytest.approx(0.33)


@pytest.mark.parametrize(
    ("kwargs", "key"),
    [
        ({"wheel_radius_m": -1.0}, "wheel_radius_m"),
        ({"encoder_ticks_per_rev": 0}, "encoder_ticks_per_rev"),
        ({"slip_left": 1.0}, "slip_left"),
        ({"right_count_sign": 2}, "right_count_sign"),
        ({"body_width_m": 0.1, "track_width_m": 0.2}, "tread_m"),
    ],
)
def test_check_names_the_bad_field(kwargs: dict[str, float], key: str) -> None:
    with pytest.raises(ValueError, match=key):
        KinematicsConfig(**kwargs).check()  # type: ignore[arg-type]
