"""The e-stop latch on disk, so it survives a crash (kill -9, power loss).

``save(latched, reason)`` writes the file atomically (temporary file, fsync, rename, fsync
of the folder) before the latch is acknowledged to anyone. ``load()`` at start-up returns
``(latched, reason)``: the stored latch, and also latched when the previous run did not
stop cleanly (its file still says ``running``), with a reason naming that. ``mark_running``
is called once the server runs, ``mark_clean_stop`` at the end of a clean shutdown (keeping
the operator's latch as it was: the shutdown's own e-stop is not stored).

The file is a small JSON document: ``{"latched": bool, "reason": str | null, "running": bool}``.
An unreadable file counts as latched (and is replaced on the next save).
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

from server.atomic import atomic_write

log = logging.getLogger("amr.estop")

ESTOP_FILE = "estop.json"
UNCLEAN_REASON = "the previous run did not stop cleanly"


class EStopStore:
    """See the module docstring."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._latched = False
        self._reason: str | None = None
        self._running = False
        self.saves = 0

    def load(self) -> tuple[bool, str | None]:
        """The latch to start with: (latched, reason)."""
        try:
            doc = json.loads(self.path.read_text(encoding="utf-8"))
            if not isinstance(doc, dict):
                raise ValueError("not an object")
            latched, reason, running = doc.get("latched"), doc.get("reason"), doc.get("running")
            if not isinstance(latched, bool) or not isinstance(running, bool):
                raise ValueError("latched and running must be booleans")
        except FileNotFoundError:
            return False, None
        except (OSError, ValueError) as exc:
            log.error("e-stop state %s is unreadable (%s): starting latched", self.path, exc)
            return True, f"e-stop state unreadable ({type(exc).__name__})"
        shown = str(reason)[:200] if reason is not None else None
        if latched:
            why = shown or "e-stop"
            log.warning("e-stop was latched when the server stopped (%s): starting latched", why)
            return True, why
        if running:
            log.warning("%s: starting with the e-stop latched", UNCLEAN_REASON)
            return True, UNCLEAN_REASON
        return False, None

    def save(self, latched: bool, reason: str | None) -> None:
        """Store the latch (atomic, fsynced). Call before acknowledging it."""
        self._latched, self._reason = latched, reason
        self._write()

    def mark_running(self) -> None:
        self._running = True
        self._write()

    def mark_clean_stop(self) -> None:
        self._running = False
        self._write()

    def _write(self) -> None:
        doc = {"latched": self._latched, "reason": self._reason, "running": self._running}
        atomic_write(self.path, json.dumps(doc), 0o644)
        self.saves += 1
