"""The one exception tree of the mapping package.

::

    MappingError
    ├── LogFormatError         a log cannot be read (names the file and, for text logs, the line)
    ├── MapFileError           a map file is malformed, truncated, too large or unsupported
    └── ReplayError            the replay output folder cannot be written

    ConfigError                (``mapping/config.py``) a robot configuration value is missing,
                               of the wrong type, out of range or unknown; names the dotted key
    ScanMatchConfigError       (``mapping/scanmatch/config.py``) the same for the [scanmatch]
                               table; both ``ValueError``, kept beside the settings models

Every class here also derives from the built-in its callers caught before the tree existed
(``ValueError`` for bad input, ``RuntimeError`` for ``ReplayError``), so ``except ValueError``
keeps working. Routine garbage in a stream is not an error: readers skip and count it.
"""

from __future__ import annotations


class MappingError(Exception):
    """Base class of every error raised by the mapping package."""


class LogFormatError(MappingError, ValueError):
    """A log cannot be read: the message names the file and, for text logs, the line."""


class MapFileError(MappingError, ValueError):
    """A map file is malformed, truncated, too large or unsupported; the message says which."""


class ReplayError(MappingError, RuntimeError):
    """The output folder cannot be written (exists, or not creatable)."""
