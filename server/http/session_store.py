"""Sessions that survive a server restart: a :class:`SessionStore` mirrored to a file.

:class:`SessionFile` is the session store :class:`server.http.auth.Auth` keeps its sessions
in when the app runs with a state dir. Every addition and removal (login, logout, expiry,
any revocation) rewrites ``<state_dir>/sessions.json`` atomically, so what is on disk is
what is in force; a restart reloads it and nobody is logged out.

* Each :class:`~server.http.sessions.Session` keeps the role and a credential digest of the
  password it was granted; ``Auth`` re-checks both against the user file on every use and
  once a second, so ``passwd`` (new password, role or removal) ends the old sessions whether
  the server was running or not when it changed.
* Expiry is kept on disk as wall-clock ns and turned back into the injected monotonic clock
  on load (the monotonic clock restarts with the machine; the wall clock does not).
* The file holds no session id, only its SHA-256 (``server.http.sessions.session_key``;
  ``"format": 2``): a leaked ``sessions.json`` gives no live cookie, even with
  ``session.key``. It is mode 0600 all the same. A file of the first format (raw ids as
  keys) is migrated on load: each id is hashed and the file rewritten at once, so the
  sessions survive the upgrade and the raw ids leave the disk.
* A missing or unreadable file starts empty (everyone logs in again) and is logged, never
  fatal: a login is cheaper than a robot server that will not start.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable
from pathlib import Path

from server.atomic import atomic_write
from server.http.sessions import Session, SessionStore, session_key

log = logging.getLogger("amr.sessions")

SESSIONS_FILE = "sessions.json"
#: 1 (no "format" key): raw session ids as keys; 2: their SHA-256 (hex).
FORMAT = 2


def _is_key(text: str) -> bool:
    return len(text) == 64 and all(c in "0123456789abcdef" for c in text)


class SessionFile(SessionStore):
    """A :class:`SessionStore` persisted to ``path`` on every change."""

    def __init__(
        self,
        path: Path,
        *,
        clock: Callable[[], int] = time.monotonic_ns,
        wall_clock: Callable[[], int] = time.time_ns,
        max_sessions: int = 10_000,
    ) -> None:
        super().__init__(max_sessions)
        self._path = Path(path)
        self._clock = clock
        self._wall = wall_clock
        self._load()

    @property
    def path(self) -> Path:
        return self._path

    def add(self, session: Session) -> None:
        super().add(session)
        self._save()

    def remove(self, key: str) -> Session | None:
        session = super().remove(key)
        if session is not None:
            self._save()
        return session

    # -- the file
    def _load(self) -> None:
        try:
            doc = json.loads(self._path.read_text(encoding="utf-8"))
            rows = doc["sessions"]
            if not isinstance(rows, dict):
                raise TypeError("sessions is not an object")
            version = doc.get("format", 1)
            if version not in (1, FORMAT):
                raise ValueError(f"unknown format {str(version)[:20]!r}")
        except FileNotFoundError:
            return
        except (OSError, ValueError, KeyError, TypeError) as exc:
            log.warning("ignoring unreadable %s (everyone logs in again): %s", self._path, exc)
            return
        now_mono, now_wall = self._clock(), self._wall()
        kept = 0
        for name, row in list(rows.items())[: self.max_sessions]:
            try:
                user, role, credential = str(row["user"]), str(row["role"]), str(row["credential"])
                expiry_wall_ns = int(row["expires_wall_ns"])
            except (KeyError, TypeError, ValueError):
                continue
            key = session_key(str(name)) if version == 1 else str(name)  # format 1: a raw id
            if expiry_wall_ns <= now_wall or not _is_key(key):
                continue
            super().add(Session(key, user, role, credential, expiry_wall_ns - now_wall + now_mono))
            kept += 1
        if kept != len(rows) or version != FORMAT:
            # drop what expired or could not be read while the server was down; a format-1
            # file is rewritten hashed at once
            self._save()
        log.info("kept %d session(s) from %s", kept, self._path)

    def _save(self) -> None:
        now_mono, now_wall = self._clock(), self._wall()
        rows = {
            s.key: {
                "user": s.username,
                "role": s.role,
                "credential": s.credential,
                "expires_wall_ns": s.expiry_ns - now_mono + now_wall,
            }
            for s in self.items()
        }
        text = json.dumps({"format": FORMAT, "sessions": rows}, sort_keys=True) + "\n"
        try:
            self._path.parent.mkdir(parents=True, exist_ok=True)
            atomic_write(self._path, text, 0o600)
        except OSError as exc:
            # The sessions stay valid in memory; only a restart would forget them.
            log.warning("cannot save %s: %s", self._path, exc)
