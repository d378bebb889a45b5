"""Sessions that survive a server restart: a dict mirrored to ``<state_dir>/sessions.json``.

:class:`SessionFile` is the mapping :class:`server.http.auth.Auth` keeps its sessions in
(session id -> ``(username, expiry monotonic ns)``). Every insertion and deletion (login,
logout, expiry, any revocation) rewrites the file atomically, so what is on disk is what is
in force; a restart reloads it and nobody is logged out.

* Expiry is kept on disk as wall-clock ns and turned back into the injected monotonic clock
  on load (the monotonic clock restarts with the machine; the wall clock does not).
* Each session records a stamp of its user's password hash. A session whose user is gone or
  whose password changed since login is dropped on lookup and on load, so ``passwd`` ends
  the sessions made with the old password whether the server runs or not.
* The file is mode 0600 next to ``session.key``: the ids are useless without the signing key
  (the cookie carries the signed id), and the key is in the same directory anyway.
* A missing or unreadable file starts empty (everyone logs in again) and is logged, never
  fatal: a login is cheaper than a robot server that will not start.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import time
from collections.abc import Callable, Iterator, MutableMapping
from pathlib import Path

log = logging.getLogger("amr.sessions")

SESSIONS_FILE = "sessions.json"

#: username -> a stamp of the user's current credentials (None: no such user).
StampOf = Callable[[str], str | None]


def password_stamp(password_hash: str) -> str:
    """A short digest of a stored password hash: changes whenever the password does."""
    return hashlib.sha256(password_hash.encode()).hexdigest()[:16]


class SessionFile(MutableMapping[str, tuple[str, int]]):
    """Session id -> (username, expiry in ``clock`` ns), persisted on every change."""

    def __init__(
        self,
        path: Path,
        stamp_of: StampOf,
        *,
        clock: Callable[[], int] = time.monotonic_ns,
        wall_clock: Callable[[], int] = time.time_ns,
    ) -> None:
        self._path = Path(path)
        self._stamp_of = stamp_of
        self._clock = clock
        self._wall = wall_clock
        self._entries: dict[str, tuple[str, int, str]] = {}  # sid -> (user, expiry, stamp)
        self._load()

    @property
    def path(self) -> Path:
        return self._path

    # -- the mapping
    def __getitem__(self, sid: str) -> tuple[str, int]:
        user, expiry, stamp = self._entries[sid]
        if self._stamp_of(user) != stamp:  # password changed or user removed: revoked
            del self[sid]
            raise KeyError(sid)
        return user, expiry

    def __setitem__(self, sid: str, value: tuple[str, int]) -> None:
        user, expiry = value
        self._entries[sid] = (user, expiry, self._stamp_of(user) or "")
        self._save()

    def __delitem__(self, sid: str) -> None:
        del self._entries[sid]
        self._save()

    def __iter__(self) -> Iterator[str]:
        return iter(list(self._entries))

    def __len__(self) -> int:
        return len(self._entries)

    # -- the file
    def _load(self) -> None:
        try:
            doc = json.loads(self._path.read_text(encoding="utf-8"))
            rows = doc["sessions"]
            if not isinstance(rows, dict):
                raise TypeError("sessions is not an object")
        except FileNotFoundError:
            return
        except (OSError, ValueError, KeyError, TypeError) as exc:
            log.warning("ignoring unreadable %s (everyone logs in again): %s", self._path, exc)
            return
        now_mono, now_wall = self._clock(), self._wall()
        kept = 0
        for sid, row in rows.items():
            try:
                user, expiry_wall_ns, stamp = str(row["user"]), int(row["expires_wall_ns"]), str(row["stamp"])
            except (KeyError, TypeError, ValueError):
                continue
            if expiry_wall_ns <= now_wall or self._stamp_of(user) != stamp:
                continue
            self._entries[str(sid)] = (user, expiry_wall_ns - now_wall + now_mono, stamp)
            kept += 1
        if kept != len(rows):
            self._save()  # drop what expired or was revoked while the server was down
        log.info("kept %d session(s) from %s", kept, self._path)

    def _save(self) -> None:
        now_mono, now_wall = self._clock(), self._wall()
        rows = {
            sid: {"user": user, "expires_wall_ns": expiry - now_mono + now_wall, "stamp": stamp}
            for sid, (user, expiry, stamp) in self._entries.items()
        }
        text = json.dumps({"sessions": rows}, sort_keys=True) + "\n"
        self._path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self._path.with_name(f".{self._path.name}.{os.getpid()}.tmp")
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                f.write(text)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, self._path)
        except OSError as exc:
            # The sessions stay valid in memory; only a restart would forget them.
            tmp.unlink(missing_ok=True)
            log.warning("cannot save %s: %s", self._path, exc)
