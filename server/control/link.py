"""The operator link as the server sees it, and the trail of link quality along the way.

Sans-I/O apart from reading ``/proc/net/wireless`` (a procfs read of a few hundred bytes):
the service calls ``heard`` for every message of the lease holder, ``pong`` for each
``Pong``, ``record`` with the pose at its control rate. The link is *lost* after
``timeout_s`` without a message; it is *good* when not lost, no gap between the holder's
messages in the last 2 s exceeded half the timeout and the last round trip is below
``good_rtt_s``. The trail keeps one point every
``spacing_m`` with the link as it was there; ``retreat_path`` is the way back along it to
the newest point recorded with a good link.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

NS = 1_000_000_000
#: Unanswered pings remembered (the oldest forgotten beyond this).
MAX_PINGS_OUT = 16
#: The link is good only if no gap between messages in this window exceeded half the timeout.
GOOD_WINDOW_NS = 2 * NS


@dataclass(frozen=True, slots=True)
class TrailPoint:
    """One point of the recorded trail, with the link quality there."""

    stamp_ns: int
    x_m: float
    y_m: float
    good: bool
    rtt_s: float | None
    gap_s: float | None
    wifi_dbm: float | None


def read_wireless_dbm(path: Path) -> float | None:
    """The signal level (dBm) of the first interface in ``/proc/net/wireless``, or None
    (no file, no interface, or a format we cannot read)."""
    try:
        lines = path.read_text(encoding="ascii", errors="replace").splitlines()
    except OSError:
        return None
    for line in lines[2:]:
        if ":" not in line:
            continue
        fields = line.split(":", 1)[1].split()
        if len(fields) < 3:
            continue
        try:
            level = float(fields[2].rstrip("."))
        except ValueError:
            continue
        # Older drivers report an unsigned 0..255 level; dBm is that minus 256.
        return level - 256.0 if level > 0 else level
    return None


class LinkMonitor:
    """Gap, round trip and Wi-Fi level of the lease holder's link; the trail (module docstring)."""

    def __init__(
        self,
        clock: Callable[[], int],
        timeout_s: float,
        good_rtt_s: float,
        spacing_m: float,
        max_points: int,
        wireless_path: Path | None = None,
    ) -> None:
        self._clock = clock
        self._timeout_ns = int(timeout_s * NS)
        self._good_rtt_s = good_rtt_s
        self._spacing_m = spacing_m
        self._wireless = wireless_path
        self.trail: deque[TrailPoint] = deque(maxlen=max_points)
        self._last_heard: int | None = None
        self._intervals: deque[tuple[int, int]] = deque()
        self._pings: dict[int, int] = {}
        self._ping_n = 0
        self.rtt_s: float | None = None
        self.wifi_dbm: float | None = None

    def reset(self) -> None:
        """A new lease holder (or none): its link starts now, round trip unknown."""
        self._last_heard = self._clock()
        self._intervals.clear()
        self.rtt_s = None

    def heard(self) -> None:
        now = self._clock()
        if self._last_heard is not None:
            self._intervals.append((now, now - self._last_heard))
            while self._intervals and now - self._intervals[0][0] > GOOD_WINDOW_NS:
                self._intervals.popleft()
        self._last_heard = now

    def ping(self) -> int:
        """Number a new ``Ping`` (sent now); returns its ``n``."""
        self._ping_n += 1
        self._pings[self._ping_n] = self._clock()
        while len(self._pings) > MAX_PINGS_OUT:
            del self._pings[next(iter(self._pings))]
        return self._ping_n

    def pong(self, n: int) -> float | None:
        """A ``Pong`` echoing ``Ping`` number ``n``; returns the round trip (s), or None for a
        number we did not send (or answered already)."""
        sent = self._pings.pop(n, None)
        if sent is None:
            return None
        self.rtt_s = (self._clock() - sent) / NS
        return self.rtt_s

    def gap_s(self) -> float | None:
        return None if self._last_heard is None else (self._clock() - self._last_heard) / NS

    def lost(self) -> bool:
        return self._last_heard is not None and self._clock() - self._last_heard > self._timeout_ns

    def good(self) -> bool:
        gap = self.gap_s()
        if gap is None or gap * NS > self._timeout_ns / 2:
            return False
        now = self._clock()
        if any(now - t <= GOOD_WINDOW_NS and d > self._timeout_ns / 2 for t, d in self._intervals):
            return False  # a long gap lately: the link is poor even if this moment is fine
        return self.rtt_s is None or self.rtt_s <= self._good_rtt_s

    def sample_wifi(self) -> float | None:
        if self._wireless is not None:
            self.wifi_dbm = read_wireless_dbm(self._wireless)
        return self.wifi_dbm

    def record(self, x_m: float, y_m: float) -> TrailPoint | None:
        """Add a trail point here if the robot moved ``spacing_m`` since the last one."""
        if self.trail:
            last = self.trail[-1]
            if math.hypot(x_m - last.x_m, y_m - last.y_m) < self._spacing_m:
                return None
        point = TrailPoint(self._clock(), x_m, y_m, self.good(), self.rtt_s, self.gap_s(), self.wifi_dbm)
        self.trail.append(point)
        return point

    def retreat_path(self, min_step_m: float = 0.5) -> list[tuple[float, float]] | None:
        """The way back along the trail to the newest point recorded with a good link,
        newest first, thinned to about ``min_step_m``; None when no point had a good link."""
        points = list(self.trail)
        target = next((i for i in range(len(points) - 1, -1, -1) if points[i].good), None)
        if target is None:
            return None
        out: list[tuple[float, float]] = []
        for p in reversed(points[target:]):
            if not out or math.hypot(p.x_m - out[-1][0], p.y_m - out[-1][1]) >= min_step_m:
                out.append((p.x_m, p.y_m))
        last = points[target]
        if out[-1] != (last.x_m, last.y_m):
            out.append((last.x_m, last.y_m))
        return out
