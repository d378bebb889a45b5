"""Login sessions: what each one was granted, and revocation when that changes.

A :class:`Session` remembers the user, the role it was granted and a fingerprint of the
password hash at login. :meth:`Auth.principal <server.http.auth.Auth.principal>` checks all
three against the current user file on every use, so a password change, a demotion or a
removal ends the session at once; :meth:`SessionStore.revoke` tells the listeners (the
websocket hub closes that session's sockets with 1008).

The store keeps plain data behind a small interface (``add``, ``get``, ``remove``,
``items``) so a persistent store can replace the in-memory one later.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Session:
    """One login. ``credential`` is a digest of the password hash at login."""

    sid: str
    username: str
    role: str
    credential: str
    expiry_ns: int


def credential_of(password_hash: str) -> str:
    """A short digest of a stored password hash (a changed password changes it)."""
    return hashlib.sha256(password_hash.encode()).hexdigest()[:32]


class SessionStore:
    """Sessions by id, in memory. ``listeners`` are called with each revoked session."""

    def __init__(self, max_sessions: int = 10_000) -> None:
        self._sessions: dict[str, Session] = {}
        self.max_sessions = max_sessions
        self.listeners: list[Callable[[Session, str], None]] = []

    def add(self, session: Session) -> None:
        self._sessions[session.sid] = session

    def get(self, sid: str) -> Session | None:
        return self._sessions.get(sid)

    def remove(self, sid: str) -> Session | None:
        return self._sessions.pop(sid, None)

    def items(self) -> Iterator[Session]:
        return iter(list(self._sessions.values()))

    def __len__(self) -> int:
        return len(self._sessions)

    def revoke(self, sid: str, reason: str) -> None:
        """End a session and tell the listeners (they close its sockets)."""
        session = self.remove(sid)
        if session is None:
            return
        for cb in list(self.listeners):
            cb(session, reason)
