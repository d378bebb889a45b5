"""``amr-console emulate DEVICE`` and ``amr-console probe DEVICE``.

Each device has a module ``drivers.<device>.cli`` exposing::

    def add_emulate_args(parser: argparse.ArgumentParser) -> None   # optional extra args
    def make_emulator(args: argparse.Namespace) -> drivers.io.emulate.Emulator
    def add_probe_args(parser: argparse.ArgumentParser) -> None     # optional extra args
    def probe(args: argparse.Namespace) -> int

``emulate`` is the same for every device (:func:`drivers.io.emulate.run`: build, serve on
``--pty`` or ``--listen``, exit 2 with a message when it cannot start). ``args`` always
carries ``pty`` (bool), ``listen`` (str | None) for emulate and ``port`` (URL), ``json``
(bool) for probe.
"""

from __future__ import annotations

import argparse
import importlib
from typing import Any

DEVICES = ("laser", "compass", "plc")


def _emulate(args: argparse.Namespace) -> int:
    from drivers.io.emulate import run

    module = importlib.import_module(f"drivers.{args.device}.cli")
    return run(args.device, module.make_emulator, args)


def _probe(args: argparse.Namespace) -> int:
    module = importlib.import_module(f"drivers.{args.device}.cli")
    return int(module.probe(args))


def _load_register_map(path: str) -> Any:
    """``--map`` of the PLC commands (a settings file, read with the settings mechanism)."""
    from server.devices.plc_map import load_register_map

    return load_register_map(path)


def register(sub: argparse._SubParsersAction[Any], *, detailed: bool = True) -> None:
    """Register ``emulate`` and ``probe``; ``detailed`` adds each device's own arguments
    (importing its driver modules)."""
    emulate = sub.add_parser("emulate", help="run a byte-level device emulator")
    emulate_devices = emulate.add_subparsers(dest="device", required=True, metavar="DEVICE")
    probe = sub.add_parser("probe", help="connect to a device, print identity and one reading")
    probe_devices = probe.add_subparsers(dest="device", required=True, metavar="DEVICE")
    for device in DEVICES:
        e = emulate_devices.add_parser(device, help=f"emulate the {device}")
        where = e.add_mutually_exclusive_group()
        where.add_argument("--pty", action="store_true", help="listen on a new pseudo-terminal")
        where.add_argument("--listen", metavar="URL", help="listen on tcp://127.0.0.1:PORT")
        e.set_defaults(func=_emulate, load_register_map=_load_register_map)
        p = probe_devices.add_parser(device, help=f"probe the {device}")
        p.add_argument("--port", required=True, metavar="URL", help="device path or socket://host:port")
        p.add_argument("--json", action="store_true", help="print one JSON object")
        p.set_defaults(func=_probe, load_register_map=_load_register_map)
        if not detailed:
            continue
        try:
            module = importlib.import_module(f"drivers.{device}.cli")
        except ImportError:
            continue
        if hasattr(module, "add_emulate_args"):
            module.add_emulate_args(e)
        if hasattr(module, "add_probe_args"):
            module.add_probe_args(p)
