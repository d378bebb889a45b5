"""GPS: pynmea2 fixtures from protocols.md 6, stream reader robustness, register scaling."""

from __future__ import annotations

import datetime as dt
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.plc.gps import KNOTS_TO_MPS, GpsFix, NmeaGpsReader, fix_from_registers, registers_from_fix

GGA = "$GPGGA,184353.07,1929.045,S,02410.506,E,1,04,2.6,100.00,M,-33.9,M,,0000*6D"
RMC = "$GPRMC,225446,A,4916.45,N,12311.12,W,000.5,054.7,191194,020.3,E*68"
RMC_VOID = "$GPRMC,123519.00,V,4807.038,N,01131.000,E,,,230394,,*24"


def test_gga_fixture() -> None:
    [fix] = NmeaGpsReader().feed(GGA + "\r\n", 7)
    assert fix.latitude_deg == pytest.approx(-19.484083333333)
    assert fix.longitude_deg == pytest.approx(24.1751)
    assert (fix.valid, fix.fix_quality, fix.satellites, fix.altitude_m) == (True, 1, 4, 100.0)
    assert fix.utc_time == dt.time(18, 43, 53, 70000, tzinfo=dt.UTC)
    assert fix.stamp_ns == 7 and fix.source == "nmea"


def test_rmc_fixtures() -> None:
    reader = NmeaGpsReader()
    [fix, void] = reader.feed(f"{RMC}\r\n{RMC_VOID}\r\n", 0)
    assert fix.latitude_deg == pytest.approx(49.274166666666666)
    assert fix.longitude_deg == pytest.approx(-123.18533333333333)
    assert fix.speed_mps == pytest.approx(0.5 * KNOTS_TO_MPS)
    assert fix.course_rad == pytest.approx(math.radians(54.7))
    assert fix.valid and fix.fix_quality == 1
    assert not void.valid and void.speed_mps is None and void.course_rad is None


def test_stream_reader_chunks_garbage_and_checksums() -> None:
    reader = NmeaGpsReader()
    stream = f"noise{GGA}\r\n{GGA[:-1]}E\r\n$GPXYZ,1,2*00\r\n" + "A" * 300 + f"\r\n{RMC}\r\n"
    fixes = []
    for i in range(0, len(stream), 7):
        fixes += reader.feed(stream[i : i + 7].encode(), 0)
    assert [f.fix_quality for f in fixes] == [1, 1]
    assert reader.checksum_errors == 2  # the altered GGA and the unknown sentence
    assert reader.bad_lines == 1  # the overlong line


@given(st.binary(max_size=400))
def test_reader_never_raises(data: bytes) -> None:
    reader = NmeaGpsReader()
    reader.feed(data, 0)
    assert reader.feed("\r\n" + GGA + "\r\n", 0)[-1].fix_quality == 1


def test_register_scaling() -> None:
    fix = fix_from_registers(481173000, 115167000, 1, 8, 5454, 3)
    assert (fix.latitude_deg, fix.longitude_deg, fix.altitude_m) == pytest.approx((48.1173, 11.5167, 545.4))
    assert fix.valid and fix.source == "registers" and fix.satellites == 8
    assert registers_from_fix(fix) == (481173000, 115167000, 1, 8, 5454)
    assert not fix_from_registers(0, 0, 0, 0, 0, 0).valid
    with pytest.raises(ValueError, match="outside the globe"):
        fix_from_registers(910000000, 0, 1, 4, 0, 0)


def test_gps_fix_is_frozen() -> None:
    fix = GpsFix(0, 1.0, 2.0, True, 1)
    with pytest.raises(AttributeError):
        fix.latitude_deg = 3.0  # type: ignore[misc]
