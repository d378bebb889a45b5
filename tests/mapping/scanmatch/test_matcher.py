"""The matcher on synthetic worlds with known offsets, and its covariance in a corridor."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mapping.scanmatch.config import ScanMatchConfig
from mapping.scanmatch.matcher import ScanMatcher
from mapping.types import Pose2D
from tests.mapping.scanmatch.world import corridor_world, room_world, scan_points

CFG = ScanMatchConfig()
CELL_M = CFG.resolution_m


def _wide_prior(sigma_xy_m: float = 0.3, sigma_theta_rad: float = math.radians(10)) -> np.ndarray:
    return np.diag([sigma_xy_m**2, sigma_xy_m**2, sigma_theta_rad**2])


def _mapped_room(at: Pose2D) -> ScanMatcher:
    matcher = ScanMatcher(CFG)
    matcher.insert(at, scan_points(room_world(), at))
    return matcher


@pytest.mark.parametrize(
    ("dx_m", "dy_m", "dtheta_deg"),
    [(0.12, -0.08, 3.0), (-0.2, 0.15, -6.0), (0.0, 0.0, 8.0), (0.27, 0.0, 0.0)],
)
def test_recovers_known_offset_within_a_cell_and_a_degree(
    dx_m: float, dy_m: float, dtheta_deg: float
) -> None:
    mapped_at = Pose2D(4.0, 5.0, 0.3)
    matcher = _mapped_room(mapped_at)
    truth = Pose2D(mapped_at.x_m + dx_m, mapped_at.y_m + dy_m, mapped_at.theta_rad + math.radians(dtheta_deg))
    rng = np.random.default_rng(1)
    points = scan_points(room_world(), truth, noise_m=0.01, rng=rng)
    # The prior is where the robot was mapped: the offset is unknown to the matcher.
    result = matcher.match(points, mapped_at, _wide_prior())
    assert result.matched
    assert math.hypot(result.pose.x_m - truth.x_m, result.pose.y_m - truth.y_m) <= CELL_M
    assert abs(result.pose.theta_rad - truth.theta_rad) <= math.radians(1.0)
    assert result.mean_score > 0.8


@settings(max_examples=15, deadline=None)
@given(
    dx=st.floats(-0.25, 0.25),
    dy=st.floats(-0.25, 0.25),
    dth=st.floats(-8.0, 8.0),
    x=st.floats(2.5, 7.5),
    th=st.floats(-math.pi, math.pi),
)
def test_random_offsets_anywhere_in_the_room(dx: float, dy: float, dth: float, x: float, th: float) -> None:
    # Along y = 5 m the robot stays clear of every wall of the room.
    mapped_at = Pose2D(x, 5.0, th)
    matcher = _mapped_room(mapped_at)
    truth = Pose2D(x + dx, 5.0 + dy, th + math.radians(dth))
    result = matcher.match(scan_points(room_world(), truth), mapped_at, _wide_prior())
    assert math.hypot(result.pose.x_m - truth.x_m, result.pose.y_m - truth.y_m) <= CELL_M
    err = (result.pose.theta_rad - truth.theta_rad + math.pi) % (2 * math.pi) - math.pi
    assert abs(err) <= math.radians(1.0)


def test_corridor_covariance_grows_along_the_axis_and_leans_on_the_prior() -> None:
    world = corridor_world()
    matcher = ScanMatcher(CFG)
    # Map the corridor from a short drive along it, as the robot would: a single scan
    # leaves the far wall as sparse dots (grazing beams), which do pin the position.
    for x_m in np.arange(-3.0, 3.01, 0.1):
        matcher.insert(Pose2D(float(x_m), 0.0, 0.0), scan_points(world, Pose2D(float(x_m), 0.0, 0.0)))
    truth = Pose2D(0.0, 0.1, math.radians(2.0))
    # The prior is off by 0.2 m along the corridor and 0.1 m across it.
    prior = Pose2D(0.2, 0.0, 0.0)
    prior_cov = _wide_prior(0.1, math.radians(5))
    result = matcher.match(scan_points(world, truth), prior, prior_cov)
    cov = result.covariance
    evals, evecs = np.linalg.eigh(cov[:2, :2])
    major = evecs[:, int(np.argmax(evals))]
    # The uncertain direction is the corridor axis (x), and it is much longer than across.
    assert abs(major[0]) > 0.99
    assert cov[0, 0] > 10.0 * cov[1, 1]
    # Along the axis the scan says nothing: the estimate stays with the prior ...
    assert abs(result.pose.x_m - prior.x_m) < 0.02
    # ... and it is almost as uncertain as the prior there, but across it the walls fix it.
    assert cov[0, 0] > 0.5 * prior_cov[0, 0]
    assert abs(result.pose.y_m - truth.y_m) <= CELL_M
    assert abs(result.pose.theta_rad - truth.theta_rad) <= math.radians(1.0)


def test_room_covariance_is_small_and_round() -> None:
    at = Pose2D(4.0, 5.0, 0.3)
    matcher = _mapped_room(at)
    result = matcher.match(scan_points(room_world(), at), at, _wide_prior())
    evals = np.linalg.eigvalsh(result.covariance[:2, :2])
    # About one cell or less, and no direction much worse than another.
    assert math.sqrt(evals.max()) <= CELL_M
    assert evals.max() < 5.0 * evals.min()


def test_too_few_points_or_empty_map_returns_the_prior() -> None:
    prior = Pose2D(1.0, 2.0, 0.5)
    cov = _wide_prior()
    empty = ScanMatcher(CFG)
    points = scan_points(room_world(), prior)
    r = empty.match(points, prior, cov)
    assert not r.matched and r.pose == prior
    mapped = _mapped_room(Pose2D(4.0, 5.0, 0.3))
    r = mapped.match(points[: CFG.min_points - 1], prior, cov)
    assert not r.matched and r.pose == prior
    np.testing.assert_array_equal(r.covariance, cov)
