"""Register map: defaults, dict/TOML loading with key-naming errors, word order, images."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.plc.gps import GpsFix
from drivers.plc.messages import (
    PlcCommands,
    PlcTelemetry,
    decode_commands,
    decode_gps_registers,
    decode_gps_text,
    decode_telemetry,
    encode_commands,
    encode_telemetry,
)
from drivers.plc.registers import (
    PlcRegisterMap,
    RegisterRef,
    from_words,
    to_words,
)


def test_default_map_layout() -> None:
    m = PlcRegisterMap()
    assert m.commands["heartbeat"] == RegisterRef(2, 0)
    assert m.commands["left_speed_mm_s"] == RegisterRef(2, 1)
    assert m.telemetry["left_count"] == RegisterRef(2, 0)
    assert m.read_spans(m.telemetry_fields()) == [(1, 0, 3), (2, 0, 14), (3, 0, 2), (4, 0, 7)]
    assert m.read_spans(m.telemetry_fields(include_gps=False)) == [(1, 0, 3), (2, 0, 14), (3, 0, 2)]


def test_32_bit_word_order_golden() -> None:
    # the pymodbus convert_to_registers(-123456, INT32, word_order="big") result
    assert to_words(-123456, 2, True, "high_first") == [65534, 7616]
    assert to_words(-123456, 2, True, "low_first") == [7616, 65534]
    assert from_words([65534, 7616], True, "high_first") == -123456
    assert to_words(0xDEADBEEF, 2, False, "high_first") == [0xDEAD, 0xBEEF]
    with pytest.raises(ValueError, match="does not fit"):
        to_words(40000, 1, True, "high_first")


@given(st.integers(min_value=0, max_value=2**32 - 1), st.sampled_from(["high_first", "low_first"]))
def test_word_packing_round_trips(value: int, order: str) -> None:
    regs = to_words(value, 2, False, order)  # type: ignore[arg-type]
    assert all(0 <= r <= 0xFFFF for r in regs)
    assert from_words(regs, False, order) == value  # type: ignore[arg-type]


def test_command_image_golden_and_round_trip() -> None:
    m = PlcRegisterMap()
    cmds = PlcCommands(0.25, -0.5, math.radians(45.0), None, 0, 1, 2, True, False, 65535)
    image = encode_commands(m, cmds)
    assert image[(2, 0)] == 65535  # heartbeat
    assert image[(2, 1)] == 250 and image[(2, 2)] == (-500) & 0xFFFF
    assert image[(3, 0)] == 450 and image[(3, 3)] == 1 and image[(3, 4)] == 0b01
    assert image[(1, 0)] == 0b01 and image[(1, 1)] == 2
    back = decode_commands(m, image)
    assert back == PlcCommands(
        0.25, -0.5, pytest.approx(math.radians(45.0)), None, 0, 1, 2, True, False, 65535
    )


@given(
    st.integers(min_value=0, max_value=2**32 - 1),
    st.integers(min_value=0, max_value=2**32 - 1),
    st.integers(min_value=-32767, max_value=32767),
    st.lists(st.integers(min_value=0, max_value=1023), min_size=8, max_size=8),
    st.sampled_from(["high_first", "low_first"]),
)
def test_telemetry_image_round_trips(left: int, right: int, speed_mm: int, ir: list[int], order: str) -> None:
    m = PlcRegisterMap(word_order=order)  # type: ignore[arg-type]
    fix = GpsFix(0, -33.8688, 151.2093, True, 2, satellites=9, altitude_m=-12.3, source="registers")
    t = PlcTelemetry(
        5, left, right, speed_mm / 1000, -speed_mm / 1000, 0.5, -0.25, tuple(ir), 2, 0x21, 0x4, fix
    )
    image = encode_telemetry(m, t)
    back = decode_telemetry(m, image, 5, decode_gps_registers(m, image, 0))
    assert (back.left_count, back.right_count, back.ir_counts) == (left, right, tuple(ir))
    assert back.left_speed_mps == speed_mm / 1000 and back.right_speed_mps == -speed_mm / 1000
    assert back.front_arm_rad == pytest.approx(0.5, abs=math.radians(0.05))
    assert (back.camera, back.status, back.faults) == (2, 0x21, 0x4)
    assert back.gps is not None
    assert (back.gps.latitude_deg, back.gps.longitude_deg) == pytest.approx((-33.8688, 151.2093), abs=1e-7)
    assert back.gps.altitude_m == pytest.approx(-12.3)


def test_nmea_text_registers() -> None:
    m = PlcRegisterMap(gps="nmea")
    t = PlcTelemetry(0, 0, 0, 0.0, 0.0, 0.0, 0.0, (0,) * 8, 1, 0, 0)
    text = "$GPRMC,225446,A,4916.45,N,12311.12,W,000.5,054.7,191194,020.3,E*68"
    image = encode_telemetry(m, t, text)
    assert image[(4, 8)] == (ord("$") << 8) | ord("G")
    assert decode_gps_text(m, image) == text
    with pytest.raises(ValueError, match="exceeds 82"):
        encode_telemetry(m, t, "x" * 83)
