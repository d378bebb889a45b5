"""Scan replies -> stamped :class:`LaserScanMsg` values (sans-I/O).

:class:`ScanStamper` owns what the driver learns from each delivered scan: the device
timer's gaps (continuous ``MD``/``MS`` scans missing by the 24-bit ms timer, wrap included)
and the host stamp of step 0 from :class:`~drivers.laser.timing.TimestampMapper`. The
driver (:mod:`drivers.laser.driver`) does the I/O and calls :meth:`ScanStamper.stamp` once
per wanted scan with its receive time.
"""

from __future__ import annotations

from typing import Protocol

from drivers.laser.messages import (
    LaserScanMsg,
    ScanCommand,
    ScanReply,
    ScipReply,
    SensorParams,
    SensorStatus,
    StatusReply,
    TimeReply,
    VersionInfo,
)
from drivers.laser.timing import TimestampMapper
from drivers.state import DeviceState

#: One mirror step of the URG-04LX: 60 s / (600 rpm * 1024 steps).
STEP_NS = 97_656
#: One mirror turn, the scan period at interval 0.
SCAN_PERIOD_NS = 100_000_000
_WRAP_MS = 1 << 24


class LaserListener(Protocol):
    """Receives the driver's output; subclass and override what you need."""

    def on_scan(self, scan: LaserScanMsg) -> None:
        """One decoded scan (called on the event loop; must not block)."""
        return None

    def on_state(self, state: DeviceState) -> None:
        """Link state changes, and about once per second while running."""
        return None


class NullListener(LaserListener):
    """Drops everything (a driver started without a listener)."""


def reply_command(reply: ScipReply) -> str:
    """The SCIP command a reply answers (``GD``, ``MD``, ``VV``, ...), to match a waiter."""
    if isinstance(reply, (ScanReply, StatusReply)):
        return reply.command
    if isinstance(reply, VersionInfo):
        return "VV"
    if isinstance(reply, SensorParams):
        return "PP"
    if isinstance(reply, SensorStatus):
        return "II"
    assert isinstance(reply, TimeReply)
    return "TM"


class ScanStamper:
    """Counts timer gaps and stamps scans for one scan command (see the module docstring)."""

    def __init__(self, scan_command: ScanCommand, timestamps: TimestampMapper | None = None) -> None:
        self.scan_command = scan_command
        self.timestamps = timestamps if timestamps is not None else TimestampMapper()
        self.gaps = 0
        self._last_scan_ms: int | None = None

    def reset(self) -> None:
        """Forget the device timer (a new session: the sensor may have been reset)."""
        self.timestamps.reset()
        self._last_scan_ms = None

    def wanted(self, scan: ScanReply) -> bool:
        """True when ``scan`` is of this command's kind and window (clusters 0 and 1 alike)."""
        c = self.scan_command
        return scan.command == c.name and (scan.first_step, scan.last_step, max(scan.cluster, 1)) == (
            c.first_step,
            c.last_step,
            max(c.cluster, 1),
        )

    def stamp(self, scan: ScanReply, received_ns: int) -> LaserScanMsg:
        """The message for ``scan`` received at host time ``received_ns``; counts gaps."""
        if scan.command[0] == "M" and self._last_scan_ms is not None:
            step_ms = SCAN_PERIOD_NS // 1_000_000 * (self.scan_command.interval + 1)
            dt_ms = (scan.timestamp_ms - self._last_scan_ms) % _WRAP_MS
            if dt_ms > step_ms * 3 // 2:
                self.gaps += round(dt_ms / step_ms) - 1
        self._last_scan_ms = scan.timestamp_ms
        # The reply's timestamp is taken at the window's last step; map it back to step 0.
        latency_ns = scan.last_step * STEP_NS
        return LaserScanMsg(
            host_stamp_ns=self.timestamps.map(scan.timestamp_ms, received_ns, latency_ns),
            device_stamp_ms=scan.timestamp_ms,
            first_step=scan.first_step,
            last_step=scan.last_step,
            cluster=max(scan.cluster, 1),
            ranges_mm=scan.ranges_mm,
        )
