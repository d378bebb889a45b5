"""The ``[plc]`` settings table -> register map (``server/devices/plc_map.py``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.plc.registers import (
    COMMAND_FIELDS,
    TELEMETRY_FIELDS,
    PlcRegisterMap,
    RegisterMapError,
    RegisterRef,
)
from server.devices.plc_map import load_register_map, register_map_from_dict
from tests.util import REPO_ROOT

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
