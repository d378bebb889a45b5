"""The PLC register map as written in a settings file: the ``[plc]`` table.

``register_map_from_dict`` validates the table with the project's one settings mechanism
(``mapping.config_schema``, pydantic; errors name the dotted key, quoted values are cut) and
builds a :class:`drivers.plc.registers.PlcRegisterMap`, which checks its own consistency.
It lives on the server side because the drivers package may not import ``mapping``; the
device CLIs get :func:`load_register_map` handed in by ``server.cli.devices``.
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from drivers.plc.infrared import AdcConfig
from drivers.plc.registers import (
    COMMAND_FIELDS,
    TELEMETRY_FIELDS,
    GpsMode,
    PlcRegisterMap,
    RegisterMapError,
    RegisterRef,
    WordOrder,
    default_refs,
)
from mapping.config_schema import build, key_name, shorten


@dataclass(frozen=True, slots=True)
class RefTable:
    """``{unit = N, address = N}`` in a file; ``unit`` omitted keeps the field's default unit."""

    address: int
    unit: int | None = None


@dataclass(frozen=True, slots=True)
class PlcTable:
    """The ``[plc]`` table as written in a file (None: keep the map's default).

    Validated by ``drivers.config_schema`` (pydantic), then turned into a
    :class:`PlcRegisterMap` by :func:`register_map_from_dict`.
    """

    commands: dict[str, RefTable] | None = None
    telemetry: dict[str, RefTable] | None = None
    word_order: WordOrder | None = None
    ir_count: int | None = None
    adc_bits: int | None = None
    adc_vref_v: float | None = None
    gps: GpsMode | None = None
    gps_poll_divider: int | None = None
    watchdog_timeout_ms: int | None = None
    max_track_speed_mm_s: int | None = None


_MAP_KEYS = (
    "word_order",
    "ir_count",
    "gps",
    "gps_poll_divider",
    "watchdog_timeout_ms",
    "max_track_speed_mm_s",
)


def register_map_from_dict(d: Mapping[str, Any]) -> PlcRegisterMap:
    """Build a map from a ``plc`` table; missing keys keep their defaults.

    ``commands``/``telemetry`` sub-tables override single fields
    (``heartbeat = {unit = 2, address = 0}``; ``unit`` may be omitted to keep the default).

    Raises:
        RegisterMapError: unknown key, wrong type or inconsistent map (message names the key).
    """
    t = build(PlcTable, d, RegisterMapError, prefix="plc")
    tables: dict[str, dict[str, RegisterRef]] = {}
    for table, specs, overrides in (
        ("commands", COMMAND_FIELDS, t.commands),
        ("telemetry", TELEMETRY_FIELDS, t.telemetry),
    ):
        refs = default_refs(specs)
        for name, ref in (overrides or {}).items():
            if name not in specs:
                known = ", ".join(sorted(specs))
                raise RegisterMapError(f"plc.{table}.{key_name(name)}: unknown field (known: {known})")
            refs[name] = RegisterRef(specs[name].default.unit if ref.unit is None else ref.unit, ref.address)
        tables[table] = refs
    default_adc = AdcConfig()
    try:
        adc = AdcConfig(
            default_adc.bits if t.adc_bits is None else t.adc_bits,
            default_adc.vref_v if t.adc_vref_v is None else t.adc_vref_v,
        )
    except ValueError as exc:
        raise RegisterMapError(shorten(f"plc.adc: {exc}")) from exc
    given = {key: value for key in _MAP_KEYS if (value := getattr(t, key)) is not None}
    try:
        return PlcRegisterMap(commands=tables["commands"], telemetry=tables["telemetry"], adc=adc, **given)
    except RegisterMapError as exc:
        raise RegisterMapError(shorten(str(exc))) from None  # the checks print the values given


def load_register_map(path: str | Path) -> PlcRegisterMap:
    """Read the ``[plc]`` table of a TOML file (the whole file when it has none)."""
    with open(path, "rb") as f:
        doc = tomllib.load(f)
    table = doc.get("plc", doc)
    if not isinstance(table, dict):
        raise RegisterMapError(f"{path}: [plc] must be a table")
    return register_map_from_dict(table)
