"""Register map: defaults, dict/TOML loading with key-naming errors, word order, images."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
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
    COMMAND_FIELDS,
    TELEMETRY_FIELDS,
    PlcRegisterMap,
    RegisterMapError,
    RegisterRef,
    from_words,
    load_register_map,
    register_map_from_dict,
    to_words,
)
from tests.util import REPO_ROOT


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


def test_map_from_dict_overrides_and_names_bad_keys() -> None:
    m = register_map_from_dict(
        {
            "word_order": "low_first",
            "ir_count": 12,
            "adc_bits": 12,
            "adc_vref_v": 3.3,
            "commands": {"camera_select": {"address": 7}},
            "telemetry": {"gps_lat_e7": {"unit": 5, "address": 100}},
        }
    )
    assert m.word_order == "low_first" and m.ir_count == 12 and m.adc.bits == 12 and m.adc.vref_v == 3.3
    assert m.commands["camera_select"] == RegisterRef(1, 7)
    assert m.telemetry["gps_lat_e7"] == RegisterRef(5, 100)
    with pytest.raises(RegisterMapError, match=r"plc\.colour: unknown key"):
        register_map_from_dict({"colour": 1})
    with pytest.raises(RegisterMapError, match=r"plc\.commands\.speed: unknown field"):
        register_map_from_dict({"commands": {"speed": {"address": 1}}})
    with pytest.raises(RegisterMapError, match=r"plc\.ir_count: expected an integer"):
        register_map_from_dict({"ir_count": "8"})
    with pytest.raises(RegisterMapError, match=r"plc\.word_order"):
        register_map_from_dict({"word_order": "middle"})
    with pytest.raises(
        RegisterMapError, match=r"plc\.commands\.left_speed_mm_s: register 1 of unit 2 overlaps heartbeat"
    ):
        register_map_from_dict({"commands": {"heartbeat": {"address": 1}}})
    with pytest.raises(RegisterMapError, match=r"plc\.adc"):
        register_map_from_dict({"adc_bits": 0})


def test_map_rejects_a_span_too_long_for_one_read() -> None:
    with pytest.raises(RegisterMapError, match="unit 2 spans"):
        register_map_from_dict({"telemetry": {"right_speed_mm_s": {"address": 300}}})


def test_load_register_map_from_toml(tmp_path: Path) -> None:
    path = tmp_path / "robot.toml"
    path.write_text(
        '[plc]\nir_count = 6\ngps = "nmea"\n[plc.commands]\nheartbeat = { unit = 1, address = 9 }\n'
    )
    m = load_register_map(path)
    assert m.ir_count == 6 and m.gps == "nmea" and m.commands["heartbeat"] == RegisterRef(1, 9)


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


_ANY = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=6),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=6), inner, max_size=3),
    max_leaves=8,
)
_REF = st.fixed_dictionaries(
    {}, optional={"unit": st.integers(0, 300) | _ANY, "address": st.integers(-1, 70_000) | _ANY}
)
_PLC_TABLES = st.fixed_dictionaries(
    {},
    optional={
        "commands": st.dictionaries(
            st.sampled_from(sorted(COMMAND_FIELDS)) | st.text(max_size=5), _REF | _ANY
        )
        | _ANY,
        "telemetry": st.dictionaries(st.sampled_from(sorted(TELEMETRY_FIELDS)), _REF, max_size=3) | _ANY,
        "word_order": st.sampled_from(["high_first", "low_first"]) | _ANY,
        "ir_count": st.integers(-1, 70) | _ANY,
        "adc_bits": st.integers(0, 30) | _ANY,
        "adc_vref_v": st.floats(-1.0, 10.0) | _ANY,
        "gps": st.sampled_from(["registers", "nmea", "none"]) | _ANY,
        "watchdog_timeout_ms": st.integers(0, 1000) | _ANY,
    },
)


@settings(max_examples=300, deadline=None)
@given(table=_PLC_TABLES | _ANY)
def test_random_tables_raise_only_register_map_errors(table: Any) -> None:
    try:
        m = register_map_from_dict(table)
    except RegisterMapError as exc:
        assert str(exc).startswith("plc") and len(str(exc)) < 400, str(exc)
        return
    # A valid map written back as a table reads the same.
    back = {
        "commands": {k: {"unit": r.unit, "address": r.address} for k, r in m.commands.items()},
        "telemetry": {k: {"unit": r.unit, "address": r.address} for k, r in m.telemetry.items()},
        "word_order": m.word_order,
        "ir_count": m.ir_count,
        "adc_bits": m.adc.bits,
        "adc_vref_v": m.adc.vref_v,
        "gps": m.gps,
        "gps_poll_divider": m.gps_poll_divider,
        "watchdog_timeout_ms": m.watchdog_timeout_ms,
        "max_track_speed_mm_s": m.max_track_speed_mm_s,
    }
    assert register_map_from_dict(back) == m


def test_register_tables_are_strict_and_cut_values() -> None:
    with pytest.raises(
        RegisterMapError, match=r"plc\.commands\.heartbeat\.address: expected an integer, got '9'"
    ):
        register_map_from_dict({"commands": {"heartbeat": {"address": "9"}}})
    with pytest.raises(
        RegisterMapError, match=r"plc\.commands\.heartbeat\.colour: unknown key \(known: address, unit\)"
    ):
        register_map_from_dict({"commands": {"heartbeat": {"address": 9, "colour": 1}}})
    with pytest.raises(RegisterMapError, match=r"plc\.gps: expected one of 'registers', 'nmea', 'none'"):
        register_map_from_dict({"gps": "y" * 10_000})
    for table in (
        {"telemetry": {"q" * 10_000: {"address": 1}}},
        {"ir_count": 10**400},
        {"adc_bits": 10**400},
    ):
        with pytest.raises(RegisterMapError) as exc:
            register_map_from_dict(table)
        assert len(str(exc.value)) < 400 and "..." in str(exc.value)


def test_documented_configuration_is_the_default_map(tmp_path: Path) -> None:
    text = (REPO_ROOT / "docs" / "plc-registers.md").read_text()
    block = text.split("## Configuration", 1)[1].split("```toml\n", 1)[1].split("```", 1)[0]
    path = tmp_path / "plc.toml"
    path.write_text(block)
    assert load_register_map(path) == PlcRegisterMap()
