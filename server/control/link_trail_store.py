"""The link-quality trail on disk, so a restart does not lose the way back.

The trail (``server.control.link.TrailPoint``, one point every ``trail_spacing_m`` driven)
is in the map frame, so it is kept only while the map is: the service restores it at
start-up when the server continues the saved map, and starts a fresh one (overwriting the
file at its first save) when the map starts empty. The file is written atomically
(``server.atomic.atomic_write``) off the event loop, at most every ``SAVE_PERIOD_S`` while
the trail changes and once at a clean stop; it holds at most ``trail_max_points`` points
(the same bound as in memory), about 80 bytes each.

Format: ``{"version": 1, "points": [[stamp_ns, x_m, y_m, good, rtt_s, gap_s, wifi_dbm], ...]}``,
oldest first. An unreadable or malformed file is logged and ignored (the trail starts
empty); a malformed point is skipped.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
from collections import deque
from collections.abc import Iterable
from pathlib import Path

from server.atomic import atomic_write
from server.control.link import TrailPoint

log = logging.getLogger("amr.autonomy")

TRAIL_FILE = "link_trail.json"
FORMAT_VERSION = 1
#: Seconds between saves while the trail grows.
SAVE_PERIOD_S = 5.0


def _opt(v: object) -> float | None:
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise ValueError(f"not a finite number: {v!r}")
    return float(v)


def _point(row: object) -> TrailPoint:
    if not isinstance(row, list) or len(row) != 7:
        raise ValueError("a point is a list of 7 fields")
    stamp, x, y, good, rtt, gap, wifi = row
    if isinstance(stamp, bool) or not isinstance(stamp, int):
        raise ValueError("stamp_ns must be an integer")
    if not isinstance(good, bool):
        raise ValueError("good must be a boolean")
    xm, ym = _opt(x), _opt(y)
    if xm is None or ym is None:
        raise ValueError("x_m and y_m are required")
    return TrailPoint(stamp, xm, ym, good, _opt(rtt), _opt(gap), _opt(wifi))


def encode_trail(points: Iterable[TrailPoint]) -> str:
    rows = [
        [p.stamp_ns, round(p.x_m, 4), round(p.y_m, 4), p.good, p.rtt_s, p.gap_s, p.wifi_dbm] for p in points
    ]
    return json.dumps({"version": FORMAT_VERSION, "points": rows}, separators=(",", ":"))


def load_trail(path: Path, max_points: int) -> list[TrailPoint]:
    """The stored trail (the newest ``max_points``), or [] when there is none or it is unreadable."""
    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
        if not isinstance(doc, dict) or doc.get("version") != FORMAT_VERSION:
            raise ValueError(f"not a version {FORMAT_VERSION} trail")
        rows = doc.get("points")
        if not isinstance(rows, list):
            raise ValueError("points must be a list")
    except FileNotFoundError:
        return []
    except (OSError, ValueError) as exc:
        log.error("link trail %s is unreadable (%s): starting a fresh trail", path, exc)
        return []
    out: list[TrailPoint] = []
    skipped = 0
    for row in rows[-max_points:] if max_points > 0 else []:
        try:
            out.append(_point(row))
        except ValueError:
            skipped += 1
    if skipped:
        log.warning("link trail %s: %d malformed points skipped", path, skipped)
    return out


def save_trail(path: Path, points: list[TrailPoint]) -> None:
    """Write the trail atomically (blocking: call it off the event loop)."""
    atomic_write(Path(path), encode_trail(points), 0o644)


class TrailSaver:
    """Saves a live trail (a deque the link monitor appends to) off the event loop: at most
    one write under way, only when it changed since the last one; ``close`` waits for it
    and writes the last state."""

    def __init__(self, path: Path, trail: deque[TrailPoint]) -> None:
        self.path = Path(path)
        self._trail = trail
        self._saved_last: TrailPoint | None = trail[-1] if trail else None
        self._saved_len = len(trail)
        self._pending: asyncio.Future[None] | None = None
        self.saves = 0

    def dirty(self) -> bool:
        last = self._trail[-1] if self._trail else None
        return last is not self._saved_last or len(self._trail) != self._saved_len

    def _snapshot(self) -> list[TrailPoint]:
        points = list(self._trail)
        self._saved_last = points[-1] if points else None
        self._saved_len = len(points)
        self.saves += 1
        return points

    def save_soon(self) -> None:
        """Start a write on the default executor (call on the event loop)."""
        if (self._pending is not None and not self._pending.done()) or not self.dirty():
            return
        points = self._snapshot()
        self._pending = asyncio.get_running_loop().run_in_executor(None, save_trail, self.path, points)
        self._pending.add_done_callback(_log_error)

    async def close(self) -> None:
        if self._pending is not None:
            with contextlib.suppress(Exception):
                await self._pending
        if self.dirty():
            try:
                await asyncio.to_thread(save_trail, self.path, self._snapshot())
            except OSError as exc:
                log.error("link trail not saved: %s", exc)


def _log_error(fut: asyncio.Future[None]) -> None:
    if not fut.cancelled() and fut.exception() is not None:
        log.error("link trail not saved: %s", fut.exception())
