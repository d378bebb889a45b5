"""The shared history: the last safety and operator events, kept on the server.

Every safety event (e-stop, watchdog, guards, lease take-overs, faults) and the server's own
start are appended to an in-memory ring of at most ``max_events`` and to
``<state_dir>/events.jsonl`` (one JSON object per line, wall-clock ``wall_ns``). A new
websocket client gets the ring as one ``EventHistory`` message right after ``Hello``, so a
reload or a second operator sees what happened before they looked.

The file is appended without fsync (the control path must not wait on the disk; a crash
loses at most the page cache's last events) and compacted to the ring when it has grown to
twice its size. Unreadable lines are skipped on load, never fatal.
"""

from __future__ import annotations

import json
import logging
import os
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path

from server.stream.protocol import PastEvent

log = logging.getLogger("amr.history")

EVENTS_FILE = "events.jsonl"
MAX_EVENTS = 200


class EventLog:
    """A bounded, persisted list of past events (oldest first)."""

    def __init__(
        self, path: Path, max_events: int = MAX_EVENTS, wall_clock: Callable[[], int] = time.time_ns
    ) -> None:
        self._path = Path(path)
        self._max = max_events
        self._wall = wall_clock
        self._events: deque[PastEvent] = deque(maxlen=max_events)
        self._lines_in_file = 0
        self._load()

    def _load(self) -> None:
        try:
            text = self._path.read_text(encoding="utf-8")
        except FileNotFoundError:
            return
        except OSError as exc:
            log.warning("cannot read %s: %s", self._path, exc)
            return
        for line in text.splitlines():
            self._lines_in_file += 1
            try:
                d = json.loads(line)
                user = d.get("user")
                ev = PastEvent(
                    int(d["wall_ns"]), str(d["kind"]), str(d["message"]), None if user is None else str(user)
                )
            except (ValueError, KeyError, TypeError, AttributeError):
                continue
            self._events.append(ev)

    def add(self, kind: str, message: str, user: str | None) -> PastEvent:
        """Record an event now; returns it."""
        ev = PastEvent(self._wall(), kind, message, user)
        self._events.append(ev)
        line = json.dumps({"wall_ns": ev.wall_ns, "kind": kind, "message": message, "user": user}) + "\n"
        try:
            if self._lines_in_file + 1 > 2 * self._max:
                self._compact()
            else:
                self._path.parent.mkdir(parents=True, exist_ok=True)
                with self._path.open("a", encoding="utf-8") as f:
                    f.write(line)
                self._lines_in_file += 1
        except OSError as exc:
            log.warning("cannot write %s: %s", self._path, exc)
        return ev

    def _compact(self) -> None:
        tmp = self._path.with_name(f".{self._path.name}.{os.getpid()}.tmp")
        with tmp.open("w", encoding="utf-8") as f:
            for ev in self._events:
                row = {"wall_ns": ev.wall_ns, "kind": ev.kind, "message": ev.message, "user": ev.user}
                f.write(json.dumps(row) + "\n")
        os.replace(tmp, self._path)
        self._lines_in_file = len(self._events)

    def recent(self) -> tuple[PastEvent, ...]:
        """The kept events, oldest first."""
        return tuple(self._events)
