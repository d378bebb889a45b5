"""Mapping the URG's 24-bit millisecond timer to host time.

The timer counts ms from power-up (or ``RS``) and wraps every 2^24 ms (~4.66 h). It is
unwrapped by counting wraps whenever it jumps back by more than half its range, and mapped
to the host clock with the smallest (receive time - latency - device time) seen over the
last ``window`` scans: that offset belongs to the scan delivered fastest, so it is the
least delayed estimate, and a window (rather than all history) follows slow clock drift.
"""

from __future__ import annotations

from collections import deque

_WRAP_MS = 1 << 24


class TimestampMapper:
    """Unwraps the 24-bit device timer and maps it to host ns (see the module docstring)."""

    def __init__(self, window: int = 50) -> None:
        self._offsets: deque[int] = deque(maxlen=window)
        self._last_ms: int | None = None
        self._wraps = 0

    def reset(self) -> None:
        self._offsets.clear()
        self._last_ms = None
        self._wraps = 0

    def map(self, device_ms: int, received_ns: int, latency_ns: int = 0) -> int:
        if self._last_ms is not None and device_ms < self._last_ms - _WRAP_MS // 2:
            self._wraps += 1
        self._last_ms = device_ms
        device_ns = (self._wraps * _WRAP_MS + device_ms) * 1_000_000
        self._offsets.append(received_ns - latency_ns - device_ns)
        return device_ns + min(self._offsets)
