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
    "server.cli_serve",  # serve, passwd
    "server.cli_mapping",  # replay, evaluate
    "server.cli_drivers",  # emulate, probe
    "server.cli_sim",  # sim-eval
    "server.cli_bench",  # bench
)


def build_parser() -> argparse.ArgumentParser:
    """Build the top-level parser with every subcommand registered."""
    parser = argparse.ArgumentParser(
        prog="amr-console",
        description="Onboard server and browser console of a tracked indoor mobile robot.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in SUBCOMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
