"""Exploration progress: the explored (known-free) area against mission time.

The planner's thread measures the known-free area of every costmap it builds
(``NavWorker.explored_m2``: cells known and at most ``free_threshold`` occupied, times the
cell area). ``ExploreProgress`` samples it once a second while an exploration mission is on
(mode ``explore`` or its ``return`` home, paused time included) and keeps the curve for the
``ExploreProgress`` message: at most ``max_samples`` points; when full, every other point
is dropped and the sampling period doubles, so a long mission keeps its whole shape in a
bounded message. The last curve stays (``active`` false) until the next exploration starts.
"""

from __future__ import annotations

from server.stream import protocol as p

NS = 1_000_000_000


class ExploreProgress:
    """The explored-area curve of the current (or last) exploration; pure, clock injected
    through ``update``'s ``now_ns``."""

    def __init__(self, max_samples: int = 120, period_s: float = 1.0) -> None:
        if max_samples < 4 or period_s <= 0:
            raise ValueError("max_samples must be >= 4 and period_s > 0")
        self._max = max_samples
        self._base_period_ns = int(period_s * NS)
        self._period_ns = self._base_period_ns
        self._start_ns: int | None = None
        self._next_ns = 0
        self._last_ns = 0
        self.active = False
        self.explored_m2: float | None = None
        self.samples: list[tuple[float, float]] = []

    def update(self, now_ns: int, exploring: bool, explored_m2: float | None) -> bool:
        """Feed the state at ``now_ns``; True when the curve changed (publish ``message``)."""
        if exploring and not self.active:
            self.active, self._start_ns, self.samples = True, now_ns, []
            self._period_ns, self._next_ns = self._base_period_ns, now_ns
        if not self.active or self._start_ns is None:
            return False
        if explored_m2 is not None:
            self.explored_m2 = explored_m2
        self._last_ns = now_ns
        changed = False
        if not exploring:
            self.active = False
            changed = True
        if self.explored_m2 is not None and (now_ns >= self._next_ns or not exploring):
            self.samples.append((round((now_ns - self._start_ns) / NS, 1), round(self.explored_m2, 2)))
            self._next_ns = now_ns + self._period_ns
            if len(self.samples) > self._max:
                self.samples = _halved(self.samples)
                self._period_ns *= 2
            changed = True
        return changed

    def message(self) -> p.ExploreProgress:
        mission_s = 0.0 if self._start_ns is None else (self._last_ns - self._start_ns) / NS
        return p.ExploreProgress(
            self.active,
            round(max(0.0, mission_s), 1),
            None if self.explored_m2 is None else round(self.explored_m2, 2),
            tuple(self.samples),
        )


def _halved(samples: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """Every other sample, keeping the first and the newest."""
    kept = samples[::2]
    if kept[-1] != samples[-1]:
        kept[-1] = samples[-1]
    return kept
