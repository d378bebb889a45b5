"""``amr-console emulate DEVICE``: the one runner every device's emulator goes through.

A device CLI module (``drivers/<device>/cli.py``) supplies only what differs:
``add_emulate_args(parser)`` and ``make_emulator(args)``, which returns either a sans-I/O
:class:`~drivers.io.host_core.EmulatorProtocol` (hosted here on a pty or TCP listener by
:func:`drivers.io.emulator_host.serve`) or a :class:`SelfHosted` emulator that owns its
own server (the PLC's pymodbus server). :func:`run` builds it, serves it until
interrupted, and turns the errors a user can cause (a bad option, a busy port, an
unreadable file) into one ``emulate DEVICE: reason`` line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import asyncio
import sys
from collections.abc import Callable
from typing import Protocol, runtime_checkable

from drivers.io.emulator_host import serve
from drivers.io.host_core import EmulatorProtocol

#: Exit code for an emulator that cannot start (bad arguments, port busy, file unreadable).
EXIT_CANNOT_START = 2


@runtime_checkable
class SelfHosted(Protocol):
    """An emulator that runs its own server (instead of being fed bytes by a host)."""

    async def start(self, pty: bool = True, listen: str | None = None) -> str:
        """Start serving; return the pty path or URL clients connect to."""
        ...

    async def close(self) -> None:
        """Stop serving."""
        ...


Emulator = EmulatorProtocol | SelfHosted


async def host(emulator: Emulator, pty: bool, listen: str | None) -> None:
    """Serve ``emulator`` on a pty (``pty``, or neither given) or on ``listen`` until cancelled.

    Prints ``listening on <path or url>`` (flushed) once clients can connect.
    """
    if not isinstance(emulator, SelfHosted):
        await serve(emulator, pty=pty, listen=listen)
        return
    try:
        where = await emulator.start(pty=pty or listen is None, listen=None if pty else listen)
        print(f"listening on {where}", flush=True)
        await asyncio.Event().wait()  # serve until interrupted
    finally:
        await emulator.close()  # also after a failed start: the server may be half up


def run(
    device: str, make_emulator: Callable[[argparse.Namespace], Emulator], args: argparse.Namespace
) -> int:
    """Build the emulator from ``args`` and serve it until interrupted.

    ``args`` carries ``pty`` (bool) and ``listen`` (str | None). Returns 0 after Ctrl-C and
    :data:`EXIT_CANNOT_START` with a message on stderr when the emulator cannot be built or
    bound (``OSError``/``ValueError``: every device's configuration errors are ``ValueError``).
    """
    try:
        emulator = make_emulator(args)
        asyncio.run(host(emulator, bool(args.pty), args.listen))
    except KeyboardInterrupt:
        return 0
    except (OSError, ValueError) as exc:
        print(f"emulate {device}: {exc}", file=sys.stderr)
        return EXIT_CANNOT_START
    return 0
