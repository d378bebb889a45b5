"""``amr-console emulate plc`` and ``amr-console probe plc`` (see server/cli/devices.py)."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import sys
from typing import TYPE_CHECKING, Any

from drivers.plc.driver import LinkError, ModbusExceptionError, PlcDriver, PlcListener
from drivers.plc.infrared import counts_to_reading
from drivers.plc.messages import PlcFault, PlcStatus
from drivers.plc.registers import PlcRegisterMap, RegisterMapError

if TYPE_CHECKING:
    from drivers.plc.emulator import PlcEmulator


def _map_arg(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--map", metavar="TOML", help="register map file with a [plc] table (default map if omitted)"
    )


def _load_map(args: argparse.Namespace) -> PlcRegisterMap:
    """The ``--map`` file read by ``args.load_register_map`` (handed in by the CLI that
    registered these arguments, ``server.cli.devices``: settings files are read there)."""
    path = getattr(args, "map", None)
    return args.load_register_map(path) if path else PlcRegisterMap()  # type: ignore[no-any-return]


def add_emulate_args(parser: argparse.ArgumentParser) -> None:
    """``--map``."""
    _map_arg(parser)


def make_emulator(args: argparse.Namespace) -> PlcEmulator:
    """An emulated PLC bus (a real pymodbus RTU server) for ``emulate``
    (run by :func:`drivers.io.emulate.run`; a bad map raises ``RegisterMapError``, a ``ValueError``)."""
    from drivers.plc.emulator import PlcEmulator

    return PlcEmulator(_load_map(args))


def add_probe_args(parser: argparse.ArgumentParser) -> None:
    """``--map`` and ``--timeout``."""
    _map_arg(parser)
    parser.add_argument("--timeout", type=float, default=0.5, help="seconds to wait for each answer")


def _flags(value: int, names: type[PlcStatus] | type[PlcFault]) -> list[str]:
    return [str(flag.name) for flag in names if value & flag]


async def probe_once(url: str, rmap: PlcRegisterMap, timeout_s: float = 0.5) -> dict[str, Any]:
    """Read every telemetry unit once, writing nothing.

    Raises:
        RuntimeError: absent port, no Modbus answer, or an exception reply (message says which).
    """
    driver = PlcDriver(url, rmap, PlcListener(), timeout_s=timeout_s, read_only=True)
    if not await driver.connect():
        raise RuntimeError(driver.state.last_error or f"cannot open {url}")
    try:
        t = await driver.poll_once()
    except LinkError as exc:
        raise RuntimeError(f"{exc}: nothing speaking Modbus RTU with this map at {url}?") from exc
    except ModbusExceptionError as exc:
        raise RuntimeError(f"{exc}: the PLCs do not match the register map") from exc
    finally:
        with contextlib.suppress(Exception):
            await driver.close()
    units = sorted({unit for unit, _, _ in rmap.read_spans(rmap.telemetry_fields())})
    return {
        "port": url,
        "units": units,
        "status": t.status,
        "status_flags": _flags(t.status, PlcStatus),
        "faults": t.faults,
        "fault_flags": _flags(t.faults, PlcFault),
        "left_count": t.left_count,
        "right_count": t.right_count,
        "left_speed_mps": t.left_speed_mps,
        "right_speed_mps": t.right_speed_mps,
        "front_arm_deg": math.degrees(t.front_arm_rad),
        "rear_arm_deg": math.degrees(t.rear_arm_rad),
        "camera": t.camera,
        "ir_counts": list(t.ir_counts),
        "ir_distance_m": [counts_to_reading(c, rmap.adc).distance_m for c in t.ir_counts],
        "gps": None
        if t.gps is None
        else {"latitude_deg": t.gps.latitude_deg, "longitude_deg": t.gps.longitude_deg, "valid": t.gps.valid},
    }


def probe(args: argparse.Namespace) -> int:
    """Print one telemetry read of the PLC bus; exit 1 when absent or foreign."""
    try:
        rmap = _load_map(args)
        result = asyncio.run(probe_once(args.port, rmap, getattr(args, "timeout", 0.5)))
    except (RuntimeError, RegisterMapError, OSError, ValueError) as exc:
        print(f"probe plc: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(result))
        return 0
    print(f"PLC bus at {result['port']}: units {result['units']} answered")
    print(f"status {result['status']:#06x} {result['status_flags']}, faults {result['faults']:#06x}")
    print(
        f"encoders L {result['left_count']} R {result['right_count']}, speeds "
        f"{result['left_speed_mps']:+.3f}/{result['right_speed_mps']:+.3f} m/s, arms "
        f"{result['front_arm_deg']:.1f}/{result['rear_arm_deg']:.1f} deg, camera {result['camera']}"
    )
    print(f"infrared counts {result['ir_counts']}, GPS {result['gps']}")
    return 0
