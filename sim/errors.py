"""The one exception tree of the sim package.

::

    SimError
    └── ByteLinkError          an emulator's bytes did not decode (a codec disagreement
                               between emulator and driver, never expected)

Bad simulation parameters raise ``ValueError`` where they are given; errors of the
emulators and codecs the simulator hosts stay ``drivers.errors.DriverError``.
"""

from __future__ import annotations


class SimError(Exception):
    """Base class of every error raised by the sim package."""


class ByteLinkError(SimError, RuntimeError):
    """An emulator's bytes did not decode (a codec disagreement, never expected)."""
