"""The ``amr-console`` command line.

Each group of subcommands lives in its own module exposing ``register(subparsers)``.
``register`` must only declare arguments and set ``func``; heavy imports (numba, numpy
kernels, FastAPI, pymodbus) happen inside the handler, so every command starts fast.
A handler returns the process exit code.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

SUBCOMMAND_MODULES = (
    "server.cli.serve",  # serve, passwd
    "server.cli.mapping",  # replay, evaluate
    "server.cli.devices",  # emulate, probe
    "server.cli.sim",  # sim-eval, sim-autonomy
    "server.cli.bench",  # bench
)


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """Build the top-level parser with every subcommand registered.

    ``command`` is the subcommand about to run, if known: the device CLIs (which import
    the drivers and their numba kernels) then add their detailed arguments only when
    ``emulate`` or ``probe`` runs, so other commands start fast.
    """
    parser = argparse.ArgumentParser(
        prog="amr-console",
        description="Onboard server and browser console of a tracked indoor mobile robot.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    detailed = command is None or command in ("emulate", "probe") or command.startswith("-")
    for name in SUBCOMMAND_MODULES:
        module = importlib.import_module(name)
        if name == "server.cli.devices":
            module.register(sub, detailed=detailed)
        else:
            module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script."""
    args_list = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(args_list[0] if args_list else None)
    args = parser.parse_args(args_list)
    try:
        return int(args.func(args))
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
