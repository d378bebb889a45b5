"""The byte path (emulators' bytes through the drivers' parsers) carries what the sim sent."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.laser.emulator import cluster_values
from sim.byte_links import byte_links
from sim.links import SCAN_CLUSTER, SCAN_FIRST_STEP, SCAN_LAST_STEP, direct_links
from sim.sensors import CompassParams, LaserParams
from sim.simulation import SimConfig, Simulation

QUIET = SimConfig(
    seed=2,
    laser=LaserParams(noise_floor_m=0.0, noise_fraction=0.0, dropout_prob=0.0),
    compass=CompassParams(yaw_noise_std_rad=0.0, disturbance_std_rad=0.0, tilt_noise_std_rad=0.0),
)


@pytest.mark.parametrize("fmt", ["nmea", "hmr3000", "xsens-mtdata", "xsens-mtdata2"])
def test_samples_survive_the_byte_path(fmt: str) -> None:
    sim = Simulation(QUIET)
    links = byte_links(sim, fmt)  # type: ignore[arg-type]
    links.tracks(0.25, 0.3)
    links.encoders(sim.now_ns)  # the poll that writes the setpoints
    for _ in range(150):
        sim.step()
    now = sim.now_ns
    scan = links.scan(now)
    assert scan is not None
    expected = cluster_values(sim.laser_ranges_mm(), SCAN_FIRST_STEP, SCAN_LAST_STEP, SCAN_CLUSTER)
    assert np.array_equal(scan.ranges_mm, expected)
    assert (scan.first_step, scan.last_step, scan.cluster) == (44, 725, 3)
    assert len(scan.ranges_mm) == 228
    assert scan.device_stamp_ms == now // 1_000_000  # the URG timer runs from power-up (t = 0)
    enc = links.encoders(now)
    left, right = sim.encoder_counts()
    assert (enc.left_count, enc.right_count) == (left % 2**32, right % 2**32)
    assert left > 0 and right > left  # the commanded turn reached the robot through registers
    samples = links.compass(now)
    assert len(samples) == 1
    yaw, pitch, roll = sim.compass_reading()
    got = samples[0]
    assert math.isclose(got.yaw_rad, yaw, abs_tol=math.radians(0.06))
    assert math.isclose(got.pitch_rad, pitch, abs_tol=math.radians(0.06))
    assert math.isclose(got.roll_rad, roll, abs_tol=math.radians(0.06))


def test_direct_and_byte_links_agree_on_the_same_state() -> None:
    a, b = Simulation(QUIET), Simulation(QUIET)
    la, lb = direct_links(a), byte_links(b)
    for link, sim in ((la, a), (lb, b)):
        link.tracks(0.3, 0.3)
        link.encoders(sim.now_ns)
        for _ in range(100):
            sim.step()
    sa, sb = la.scan(a.now_ns), lb.scan(b.now_ns)
    assert sa is not None and sb is not None
    assert np.array_equal(sa.ranges_mm, sb.ranges_mm)
    assert la.encoders(a.now_ns) == lb.encoders(b.now_ns)
