"""Streaming log readers and format detection.

Every reader is a generator of the typed events in :mod:`mapping.logs.events`, in time
order, with constant memory. :func:`open_log` looks at a file's first bytes (and its name)
to pick the reader:

| format | detected by | module |
| --- | --- | --- |
| ``breezyslam`` | first line has 707 tokens | ``breezyslam.py`` |
| ``rosbag`` | ``#ROSBAG V2.0`` magic, or a ROS 2 bag folder | ``rosbag.py`` |
| ``carmen`` | ``.clf`` name or a CARMEN keyword first | ``carmen.py`` |
| ``mcap`` | the MCAP magic | ``mcap_log.py`` (``read_events(path)``) |
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

from mapping.errors import LogFormatError
from mapping.logs.events import CompassEvent, EncoderEvent, LogEvent, OdometryEvent, ScanEvent, UrgScan

__all__ = [
    "CompassEvent",
    "EncoderEvent",
    "LogEvent",
    "LogFormatError",
    "OdometryEvent",
    "OpenedLog",
    "ScanEvent",
    "UrgScan",
    "detect_format",
    "open_log",
]

ROSBAG1_MAGIC = b"#ROSBAG V2.0"
MCAP_MAGIC = b"\x89MCAP0\r\n"
_HEAD_BYTES = 65_536

_MODULES = {
    "breezyslam": "mapping.logs.breezyslam",
    "rosbag": "mapping.logs.rosbag",
    "carmen": "mapping.logs.carmen",
    "mcap": "mapping.logs.mcap_log",
}


@dataclass(frozen=True)
class OpenedLog:
    """A log whose format is known. Call :meth:`events` (repeatably) to stream it."""

    path: Path
    format: str
    _reader: Callable[[Path], Iterator[LogEvent]]
    _counter: Callable[[Path], int | None] | None = None

    def events(self) -> Iterator[LogEvent]:
        """A fresh generator of the log's events."""
        return self._reader(self.path)

    def scan_count(self) -> int | None:
        """How many scans the log holds (a cheap pass or an index), None if unknown."""
        return None if self._counter is None else self._counter(self.path)


def detect_format(path: str | Path) -> str:
    """Name the format of ``path`` (see the module table).

    Raises:
        LogFormatError: unreadable, empty, or none of the known formats.
    """
    from mapping.logs.breezyslam import looks_like_breezyslam
    from mapping.logs.carmen import looks_like_carmen

    path = Path(path)
    if path.is_dir():
        if (path / "metadata.yaml").is_file():
            return "rosbag"
        raise LogFormatError(f"{path}: a folder, but not a ROS 2 bag (no metadata.yaml)")
    try:
        with path.open("rb") as f:
            head = f.read(_HEAD_BYTES)
    except OSError as exc:
        raise LogFormatError(f"{path}: cannot open the log: {exc.strerror or exc}") from exc
    if not head:
        raise LogFormatError(f"{path}: the log is empty")
    if head.startswith(ROSBAG1_MAGIC):
        return "rosbag"
    if head.startswith(MCAP_MAGIC):
        return "mcap"
    if path.suffix.lower() == ".bag":
        raise LogFormatError(f"{path}: cannot read ROS bag: no '#ROSBAG V2.0' header")
    if looks_like_breezyslam(head):
        return "breezyslam"
    if path.suffix.lower() == ".clf" or looks_like_carmen(head):
        return "carmen"
    raise LogFormatError(
        f"{path}: unrecognised log format "
        "(expected a BreezySLAM .dat, a ROS bag, a CARMEN .clf or an MCAP file)"
    )


def open_log(path: str | Path) -> OpenedLog:
    """Detect the format of ``path`` and return a handle that streams its events.

    Raises:
        LogFormatError: see :func:`detect_format`; also when the format's reader module
            is not available.
    """
    path = Path(path)
    fmt = detect_format(path)
    try:
        module = importlib.import_module(_MODULES[fmt])
    except ModuleNotFoundError as exc:
        raise LogFormatError(f"{path}: {fmt} logs are not supported in this build ({exc})") from exc
    counter = getattr(module, "count_scans", None)
    return OpenedLog(path, fmt, module.read_events, counter)
